# PLAS run configuration. The schema (plas/config.py: `plas_schema`, the first entry below) holds every key,
# its type, its check, its doc line and its default (the paper's MuJoCo hyper-parameters, appendix A); this file
# and its groups hold only values: the groups' choices, what differs, Hydra's settings and the paths below.
# `python -m plas.config` lists every setting.
defaults:
  - plas_schema
  - _self_
  - network: paper
  - max_latent_action: mla2
  - perturbation: eps0
  - dataset: hopper-medium   # after the groups it may override (medium-replay -> small CVAE, ...)
  - logger: csv              # experiment tracking: csv (the run's files only), tensorboard, mlflow, wandb
  - experiment: null
  # Hydra's job logging to the console only: its file (<job>.log) stayed empty, and console.log already keeps the
  # run's lines and its logging records.
  - override hydra/job_logging: stdout

# Trained CVAEs are cached here, keyed by (dataset content, CVAE settings, seed). Relative paths are
# taken from the directory plas was launched in.
cvae_cache_dir: ${oc.env:PLAS_CVAE_CACHE,outputs/cvae_cache}
# Datasets that plas makes itself (e.g. the quickstart's) go here.
data_dir: ${oc.env:PLAS_DATA_DIR,outputs/datasets}

hydra:
  run:
    dir: outputs/runs/${dataset.name}/${now:%Y-%m-%d_%H-%M-%S}_seed${seed}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  help:   # `plas --help`
    app_name: plas
    template: |-
      plas: train PLAS (a CVAE of the behaviour policy, then a deterministic policy in its latent space, with an
      optional perturbation layer) on a D4RL-style dataset; one run, or a sweep with -m.

        plas experiment=quickstart                       the main job: small, nothing downloaded (a few minutes)
        plas dataset=hopper-medium-replay seed=1         one run at the paper's settings for that dataset
        plas -m +sweep=figure6 hydra/launcher=list       list a sweep's jobs (-m runs them; docs/SWEEPS.md)
        plas dataset=hopper-medium --cfg job             print the composed settings and stop

      == Groups (group=option) ==
      $APP_CONFIG_GROUPS

      == Main settings (key=value; `python -m plas.config` lists every key with its doc line) ==
        seed, device (auto|cpu|cuda), cvae.steps, policy.steps, policy.max_latent_action,
        perturbation.epsilon, eval.every, eval.episodes, dataset.path, dataset.source (d4rl|local|local-small),
        cvae_cache_dir ($$PLAS_CVAE_CACHE), data_dir ($$PLAS_DATA_DIR)

      == Other commands (each has --help) ==
        plas-batched   several runs differing in seed / max latent action / epsilon, trained as one batched model
        plas-sweep     list a sweep, price it, summarise its results, print it as plas-batched commands
                       (list, cost, summary, batched)
        plas-collect   make a D4RL-style dataset with D4RL's recipe (SAC, then medium / medium-replay / expert)
        plas-eval      evaluate a run's policy.pt again, record MP4s, export it (TorchScript / ONNX)
        plas-analysis  the appendix's tables and figures from run directories (= python -m analysis)
        plas-bench     benchmarks (BENCHMARKS.md; --suite gpu: the prepared measurement of a CUDA device)

      Tab completion: eval "$$(plas -sc install=bash)"   (zsh: install=zsh; fish: install=fish)
      Hydra's own options: plas --hydra-help
  # .hydra/ (Hydra's record of the settings) is written for a new run only: re-running, resuming or a second
  # process aimed at a run directory leave the record of the command that started it (plas.train.run_dir)
  output_subdir: ${plas_hydra_record:${hydra.runtime.output_dir}}
  callbacks:
    composed:   # until the job starts, Hydra's errors are reported by `plas` in one line (plas/cli/composing.py)
      _target_: plas.cli.composing.ComposingDone
