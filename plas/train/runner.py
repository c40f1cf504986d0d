"""One PLAS run: check everything (`RunInputs`), the CVAE phase (trained or reused from the cache), the policy
phase with periodic evaluation and checkpoints, and the run directory's files (`RunDirectory`)."""

from __future__ import annotations

import time
from functools import cached_property
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig

from plas.algo import make_policy_trainer
from plas.algo.networks import CVAE, LatentPolicy
from plas.algo.plas import PolicyTrainer
from plas.config import SettingError, settings_digest
from plas.data.batch import TensorBuffer
from plas.data.sources import behaviour_returns, fingerprint, load_transitions
from plas.envs.evaluator import Evaluator
from plas.files import DamagedFile, check_torch
from plas.policy import save_policy
from plas.train.baseline import decoder_baseline
from plas.train.cvae_cache import check_cache_entries, cvae_key, cvae_phase
from plas.train.interrupt import Interrupted
from plas.train.loop import Diverged, Pruned, check_finite, to_floats, train_loop
from plas.train.modes import check_device_settings, step_function, use_device
from plas.train.prepare import RunInputs
from plas.train.provenance import now, provenance
from plas.train.run_dir import POLICY, SUMMARY, RunDirectory, RunRefused, load_summary
from plas.train.tracking import Tracking
from plas.utils import flush_denormals, resolve_device, resolve_path, set_seed, unwritable

CHECKPOINT_KEYS = ("trainer", "step", "evals", "generator", "torch_rng")  # and "run", its identity


def make_evaluator(cfg: DictConfig, inputs: RunInputs, device: torch.device) -> Evaluator | None:
    if not inputs.evaluate:
        return None
    return Evaluator(str(cfg.dataset.env_id), int(cfg.eval.episodes), int(cfg.seed), device,
                     cfg.dataset.max_episode_steps)


def evaluation_row(step: int, returns: np.ndarray, inputs: RunInputs, start: float) -> dict:
    """One row of eval.csv."""
    return {"step": step, "return_mean": float(returns.mean()), "return_std": float(returns.std()),
            "normalized_score": inputs.normalize(float(returns.mean())), "episodes": len(returns),
            "wall_seconds": round(time.time() - start, 3)}


def policy_checkpoint(trainer: PolicyTrainer, step: int, evals: list[dict], generator: torch.Generator,
                      identity: dict) -> dict:
    """Everything a resume needs, as tensors, numbers and strings (it loads with weights_only=True), and the
    identity of the run it belongs to."""
    return {"trainer": trainer.state_dict(), "step": step, "evals": evals, "generator": generator.get_state(),
            "torch_rng": torch.get_rng_state(), "run": identity}


def check_checkpoint(state, path: Path, identity: dict, steps: int) -> None:
    """Refuse (RunRefused, one line) a checkpoint that is not a plas policy checkpoint or belongs to another run:
    other settings (their digest), seed, data or CVAE."""
    if not isinstance(state, dict) or any(k not in state for k in CHECKPOINT_KEYS):
        raise RunRefused(f"{path} is not a plas policy checkpoint (it lacks {', '.join(CHECKPOINT_KEYS)}); "
                         "not resumed: delete it to start the policy phase again, or use another hydra.run.dir")
    theirs = state.get("run")
    if not isinstance(theirs, dict):
        raise RunRefused(f"{path} does not say which run it belongs to (written by an older plas); not resumed: "
                         "delete it to start the policy phase again, or use another hydra.run.dir")
    differ = [f"{k} {theirs.get(k)!r} there, {v!r} here" for k, v in identity.items() if theirs.get(k) != v]
    if differ:
        raise RunRefused(f"{path} belongs to another run ({'; '.join(differ)}); not resumed into this one: use "
                         "another hydra.run.dir, or delete the checkpoint to start this run's policy phase again")
    if not isinstance(state["step"], int) or not 0 <= state["step"] <= steps:
        raise RunRefused(f"{path} is at step {state['step']!r}, outside this run's 0..{steps} policy steps")


class Run:
    """One run into one directory. on_eval(step, eval_row, evaluation_index), if given, sees each evaluation
    and may raise Pruned. group_dir: the directory of the sweep (or plas-batched's members) the run belongs to,
    which names its trackers' group."""

    def __init__(self, cfg: DictConfig, run_dir: Path, inputs: RunInputs, on_eval=None,
                 group_dir: Path | None = None):
        self.cfg, self.inputs, self.on_eval, self.group_dir = cfg, inputs, on_eval, group_dir
        self.tracking = Tracking()  # the logger group's trackers, once the directory exists
        self.dir = RunDirectory(run_dir)
        self.device = resolve_device(str(cfg.device))
        check_device_settings(cfg, self.device)
        use_device(self.device)
        self.start = time.time()
        self.digest = settings_digest(cfg)
        self.resume: tuple[dict, Path] | None = None  # the checkpoint to resume from (check_files)
        self.provenance = provenance(self.device, now())
        self.baseline: dict | None = None  # the decoder's evaluation at z = 0, once the CVAE is there
        self.cvae_key: str | None = None
        self.behaviour = behaviour_returns(cfg.dataset, inputs.files)

    @cached_property
    def identity(self) -> dict:
        """What a checkpoint must match to be resumed here (settings_digest leaves the seed out: it is beside it)."""
        d, inputs = self.inputs.data, self.inputs
        return {"settings_digest": self.digest, "seed": int(self.cfg.seed), "data_fingerprint": inputs.fingerprint,
                "cvae_key": cvae_key(inputs.fingerprint, self.cfg, d.obs_dim, d.action_dim, inputs.max_action)}

    def log_losses(self, phase: str):
        """The loop's on_log for this run: floats, the divergence check, a train_log.jsonl row."""
        def on_log(step: int, metrics: dict[str, torch.Tensor]) -> str:
            values = to_floats(metrics)
            check_finite(phase, step, values)
            self.dir.log({"phase": phase, "step": step, **values})
            self.tracking.log_train(phase, step, values)
            return f"loss={next(iter(values.values())):.4g}"
        return on_log

    def summary(self, status: str, evals: list[dict], cvae_reused: bool | None, policy_step: int,
                error: str | None = None, cvae_key: str | None = None) -> dict:
        """Write summary.json (docs/OUTPUTS.md) and return it."""
        cfg, k = self.cfg, int(self.cfg.eval.last_k)
        last = evals[-1] if evals else None
        norm = [e["normalized_score"] for e in evals[-k:] if e["normalized_score"] is not None]
        rets = [e["return_mean"] for e in evals[-k:]]
        out = {
            "settings_digest": self.digest, "data_fingerprint": self.inputs.fingerprint,
            "dataset": str(cfg.dataset.name), "env_id": cfg.dataset.env_id, "seed": int(cfg.seed),
            "max_latent_action": float(cfg.policy.max_latent_action),
            "epsilon": float(cfg.perturbation.epsilon), "status": status,
            "final_return": last["return_mean"] if last else None,
            "final_normalized_score": last["normalized_score"] if last else None,
            "last_k": k, "last_k_return": float(np.mean(rets)) if rets else None,
            "last_k_normalized_score": float(np.mean(norm)) if norm else None,
            "cvae_reused": cvae_reused, "cvae_key": cvae_key, "policy_steps_done": policy_step,
            "policy_steps": int(cfg.policy.steps), "cvae_steps": int(cfg.cvae.steps),
            "transitions": len(self.inputs.data), "dataset_files": self.inputs.files,
            "decoder_baseline": self.baseline, "data_behaviour": self.behaviour,
            "wall_seconds": round(time.time() - self.start, 3), "device": str(self.device), "error": error,
            "provenance": {**self.provenance, "ended_at": None if status == "running" else now()},
            # eval.csv is written before this summary and not after it: its digest makes a hand-edited row visible
            "eval_csv_sha256": None if status == "running" else self.dir.evals_sha256(),
        }
        self.dir.write_summary(out)
        if status != "running":
            self.tracking.finish(status, out)
        return out

    def check_files(self) -> None:
        """Before anything is written: the checkpoint to resume (intact, data only, this run's) and the cache
        entries the CVAE phase would read (data only). Damaged files are set aside (with a line); an unsafe
        file or another run's checkpoint is refused (RunRefused / UnsafeFile, one line)."""
        self.resume = self.dir.load_checkpoint(self.device)
        if self.resume is not None:
            check_checkpoint(*self.resume, self.identity, int(self.cfg.policy.steps))
        check_cache_entries(self.cfg, self.identity["cvae_key"])

    def open_tracking(self) -> None:
        self.tracking = Tracking.open(self.cfg, self.dir.path, self.digest, self.inputs.fingerprint,
                                      self.group_dir)

    def end_summary(self, *args) -> None:
        """The summary of a run that stops on an error or a signal, if it can still be written (on a full
        disk or in a read-only directory, the error that stopped the run says so)."""
        try:
            self.summary(*args)
        except OSError:
            pass

    def cvae_phase(self, buffer: TensorBuffer) -> tuple[CVAE, bool, str]:
        cvae, reused, self.cvae_key = cvae_phase(self.cfg, self.inputs, buffer, self.device, self.log_losses("cvae"))
        return cvae, reused, self.cvae_key

    def write_policy(self, policy: LatentPolicy, evals: list[dict]) -> None:
        """policy.pt: the trained policy with what acting and evaluating it as this run did need (plas.policy)."""
        cfg, ds = self.cfg, self.cfg.dataset
        save_policy(self.dir.policy_path, policy, env_id=None if ds.env_id is None else str(ds.env_id),
                    max_episode_steps=ds.max_episode_steps, dataset=str(ds.name), seed=int(cfg.seed),
                    eval_episodes=int(cfg.eval.episodes), reference_returns=list(self.inputs.ref or []) or None,
                    settings_digest=self.digest, data_fingerprint=self.inputs.fingerprint, cvae_key=self.cvae_key,
                    provenance=self.provenance, policy_steps=int(cfg.policy.steps),
                    final_evaluation=evals[-1] if evals else None)

    def evaluate_baseline(self, cvae: CVAE, key: str, evaluator: Evaluator | None) -> None:
        """The decoder at z = 0 with the policy's evaluation episodes (reused with a reused CVAE)."""
        if evaluator is None:
            return
        self.baseline = decoder_baseline(self.cfg, cvae, key, evaluator, self.inputs.normalize)
        self.dir.write_baseline(self.baseline)
        self.tracking.log_baseline(self.baseline)
        score = self.baseline["normalized_score"]
        print(f"[plas] decoder baseline (z = 0): return {self.baseline['return_mean']:.1f}"
              + (f" (normalised {score:.1f})" if score is not None else "")
              + (" (cached with the CVAE)" if self.baseline["reused"] else ""), flush=True)

    def policy_phase(self, cvae: CVAE, buffer: TensorBuffer, evals: list[dict], evaluator: Evaluator | None) -> int:
        cfg, d = self.cfg, self.inputs.data
        trainer = make_policy_trainer(cvae, d.obs_dim, d.action_dim, cfg.policy, cfg.perturbation)
        step, steps = 0, int(cfg.policy.steps)
        if self.resume is not None:
            (state, path), self.resume = self.resume, None
            trainer.load_state_dict(state["trainer"])
            buffer.generator.set_state(state["generator"])
            torch.set_rng_state(state["torch_rng"])
            step = int(state["step"])
            evals[:] = state["evals"]
            self.dir.write_evals(evals)  # drop evaluations made after the checkpoint (they will be made again)
            print(f"[plas] policy phase: resuming from step {step} ({path})", flush=True)
        self.dir.truncate_log("policy", step)  # (also without a checkpoint: a killed first attempt's rows go)

        def save(s: int) -> None:
            self.dir.save_checkpoint(policy_checkpoint(trainer, s, evals, buffer.generator, self.identity))

        def evaluate(s: int) -> str | None:
            if evaluator is None or (s % int(cfg.eval.every) != 0 and s != steps):
                return None
            row = evaluation_row(s, evaluator(trainer.policy), self.inputs, self.start)
            evals.append(row)
            self.dir.write_evals(evals)
            self.tracking.log_eval(s, row)
            if self.on_eval is not None:
                self.on_eval(s, row, len(evals))
            score = row["normalized_score"]
            return f"eval={row['return_mean']:.1f}" + (f" ({score:.1f})" if score is not None else "")

        batch_size = int(cfg.policy.batch_size)
        update = step_function(lambda: trainer.update(buffer.sample(batch_size)), cfg, "policy", self.device,
                               [buffer.generator])
        train_loop("policy", update, steps=steps, start_step=step,
                   log_every=int(cfg.log.every), checkpoint_every=int(cfg.checkpoint.every),
                   on_log=self.log_losses("policy"), save=save, on_step=evaluate, tensors=trainer.named_tensors)
        save(steps)
        self.dir.save_final_policy(trainer.policy.state_dict())
        self.write_policy(trainer.policy, evals)
        return steps

    def execute(self) -> dict:
        cfg = self.cfg
        self.dir.create()
        self.open_tracking()
        set_seed(int(cfg.seed))
        evals: list[dict] = []
        self.summary("running", evals, None, 0)
        cvae_reused, key, step, evaluator = None, None, 0, None
        try:
            buffer = TensorBuffer.from_transitions(self.inputs.data, device=self.device, seed=int(cfg.seed))
            print(f"[plas] dataset {cfg.dataset.name}: {len(buffer)} transitions from "
                  f"{', '.join(self.inputs.files)} on {self.device}", flush=True)
            evaluator = make_evaluator(cfg, self.inputs, self.device)
            cvae, cvae_reused, key = self.cvae_phase(buffer)
            self.evaluate_baseline(cvae, key, evaluator)
            set_seed(int(cfg.seed) + 1)  # the policy phase's randomness does not depend on the CVAE's origin
            buffer.generator.manual_seed(int(cfg.seed) + 1)
            step = self.policy_phase(cvae, buffer, evals, evaluator)
        except Diverged as e:
            print(f"[plas] {e}", flush=True)
            return self.summary("diverged", evals, cvae_reused, step, str(e), key)
        except Pruned as e:
            print(f"[plas] {e}", flush=True)
            return self.summary("pruned", evals, cvae_reused, e.step, str(e), key)
        except KeyboardInterrupt as e:  # Ctrl-C / SIGTERM (plas.train.interrupt): the command says how to resume
            ours = isinstance(e, Interrupted)  # (a plain KeyboardInterrupt where no handler was installed)
            steps_done = (e.resume_step or 0) if ours and e.phase == "policy" else step
            self.end_summary("interrupted", evals, cvae_reused, steps_done,
                             e.where() if ours else "interrupted (KeyboardInterrupt)", key)
            raise
        except BaseException as e:
            self.end_summary("failed", evals, cvae_reused, step, f"{type(e).__name__}: {e}", key)
            raise
        finally:  # trials may run one after another in one process: free the envs
            if evaluator is not None:
                evaluator.close()
        return self.summary("completed", evals, cvae_reused, step, None, key)


def check_cache_dir(cfg: DictConfig, inputs: RunInputs) -> None:
    """The CVAE cache must take the run's CVAE, unless it already holds it (a read-only shared cache then
    serves): one line naming the setting before anything is written."""
    cache = resolve_path(cfg.cvae_cache_dir)
    d = inputs.data
    key = cvae_key(inputs.fingerprint, cfg, d.obs_dim, d.action_dim, inputs.max_action)
    problem = unwritable(cache)
    if problem and not (cache / f"cvae-{key}.pt").is_file():
        raise SettingError(f"setting 'cvae_cache_dir' ({cache}): {problem}, and it does not hold this run's CVAE")


def _check_same_data(cfg: DictConfig, run_dir: Path, summary: dict) -> None:
    """dataset.path is not in the settings digest (the data's content is, through its fingerprint): a completed
    run found where this command names a file of its own must have been trained on that file's content. (Files
    found by a pattern or made on first use are not read here: a skip never makes a dataset.)"""
    ds = cfg.dataset
    path = resolve_path(ds.path) if ds.path and not ds.sources and "{name}" not in str(ds.path) else None
    if path is None or not path.is_file() or summary.get("data_fingerprint") is None:
        return
    data, _ = load_transitions(ds)
    if fingerprint(data) != summary["data_fingerprint"]:
        raise RunRefused(f"run directory {run_dir} holds a completed run on other data (data_fingerprint "
                         f"{summary['data_fingerprint']!r} there, {fingerprint(data)!r} for {path} here): give this "
                         "run another hydra.run.dir")


def completed_summary(cfg: DictConfig, run_dir: Path, say: bool = True) -> dict | None:
    """The summary of a completed run of these settings in run_dir, else None. A damaged summary.json is not
    trusted (a line says so): the run is resumed from its checkpoint, or trained again. A completed run of other
    settings or another seed is refused (RunRefused), not returned as this command's result."""
    if not (Path(run_dir) / SUMMARY).is_file():
        return None
    summary, problem = load_summary(run_dir)
    if problem is not None and say:
        print(f"[plas] {Path(run_dir) / SUMMARY}: {problem}; not trusted: the run resumes from its checkpoint "
              "(or starts again without one)", flush=True)
    if summary is None or summary.get("status") != "completed":
        return None
    here = {"settings_digest": settings_digest(cfg), "seed": int(cfg.seed)}
    differ = [f"{k} {summary[k]!r} there, {v!r} here" for k, v in here.items() if summary.get(k, v) != v]
    if differ:
        raise RunRefused(f"run directory {run_dir} holds a completed run of other settings ({'; '.join(differ)}): "
                         "give this run another hydra.run.dir")
    _check_same_data(cfg, run_dir, summary)
    policy_file = Path(run_dir) / POLICY
    try:  # the run's product: a completed run whose policy.pt is damaged or gone is finished again (rewriting it)
        check_torch(policy_file)
    except (DamagedFile, OSError) as e:
        if say:
            print(f"[plas] {policy_file}: {e.reason if isinstance(e, DamagedFile) else e.strerror or e}; the run is "
                  "finished again from its checkpoint (or trained again without one)", flush=True)
        return None
    return summary


def run(cfg: DictConfig, run_dir: Path, on_eval=None, group_dir: Path | None = None) -> dict:
    """Validate and load (raising SettingError / DatasetError / RunRefused before anything is written), then
    train, holding the run directory (RunBusy if another process has it). on_eval(step, eval_row,
    evaluation_index), if given, sees each evaluation and may raise Pruned; group_dir: the sweep directory of a
    multirun's job."""
    done = completed_summary(cfg, run_dir)
    if done is None:
        with RunDirectory(run_dir).held():
            done = completed_summary(cfg, run_dir, say=False)  # (another process may have completed it meanwhile)
            if done is None:
                inputs = RunInputs(cfg)
                check_cache_dir(cfg, inputs)
                if cfg.flush_denormals:
                    flush_denormals(True)  # process-wide; see plas.utils.flush_denormals
                job = Run(cfg, run_dir, inputs, on_eval, group_dir)
                job.check_files()
                return job.execute()
    print(f"[plas] {run_dir} already completed; skipping (delete summary.json to run it again)", flush=True)
    return done
