"""Config tests: every dataset file and preset composes; the paper's per-dataset defaults hold; the schema is
every key and documents each; bad settings are refused with one line naming the key, on the command line
before anything is written."""

import subprocess
from dataclasses import fields
from pathlib import Path

import pytest
from conftest import PLAS
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from plas.cli.batched import main as plas_batched
from plas.config import (
    SETTINGS,
    Config,
    CVAEConfig,
    EvalConfig,
    PerturbationConfig,
    PolicyConfig,
    SettingError,
    check_overrides,
    composition_error,
    setting_for,
    validate,
)

CONF = Path(__file__).resolve().parent.parent / "conf"
LOCOMOTION = [f"{env}-{level}" for env in ("hopper", "halfcheetah", "walker2d")
              for level in ("random", "medium", "medium-replay", "medium-expert", "expert")]
TABLE2 = [n for n in LOCOMOTION if not n.endswith("-expert") or n.endswith("medium-expert")] + [
    "hopper-medium-expert-b"]


def cfg_for(*overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def options(group):
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def test_table2_has_13_datasets_and_all_have_files():
    assert len(TABLE2) == 13
    assert set(LOCOMOTION + ["hopper-medium-expert-b"]) <= set(options("dataset"))


@pytest.mark.parametrize("dataset", options("dataset"))
def test_every_dataset_file_composes_and_validates(dataset):
    cfg = cfg_for(f"dataset={dataset}", "dataset.path=/some/file.hdf5")
    OmegaConf.resolve(cfg)
    if not cfg.dataset.get("sources"):
        validate(cfg)
    assert cfg.dataset.name


@pytest.mark.parametrize("experiment", options("experiment"))
def test_every_experiment_composes_and_validates(experiment):
    cfg = cfg_for(f"experiment={experiment}", "dataset.path=/some/file.hdf5")
    OmegaConf.resolve(cfg)
    validate(cfg)


@pytest.mark.parametrize("dataset", LOCOMOTION + ["hopper-medium-expert-b"])
def test_paper_defaults_per_dataset(dataset):
    cfg = cfg_for(f"dataset={dataset}")
    assert cfg.dataset.name == dataset
    env = dataset.split("-")[0]
    assert cfg.dataset.env_id == {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5",
                                  "walker2d": "Walker2d-v5"}[env]
    small = dataset.endswith("medium-replay")
    assert list(cfg.cvae.hidden) == ([128, 128] if small else [750, 750])
    assert list(cfg.policy.hidden) == [400, 300] and list(cfg.perturbation.hidden) == [400, 300]
    mla = 0.5 if dataset in ("hopper-medium-replay", "halfcheetah-medium-expert") else 2.0
    assert cfg.policy.max_latent_action == mla
    assert cfg.policy.lmbda == 1.0 and cfg.policy.steps == 500_000 and cfg.cvae.steps == 500_000
    assert cfg.policy.batch_size == 100 and cfg.cvae.batch_size == 100
    assert (cfg.policy.actor_lr, cfg.policy.critic_lr, cfg.cvae.lr) == (1e-4, 1e-3, 1e-4)
    assert cfg.policy.tau == 0.005 and cfg.policy.discount == 0.99 and cfg.cvae.kl_weight == 0.5
    assert cfg.perturbation.epsilon == 0.0 and cfg.cvae.latent_dim is None


def test_medium_expert_b_concatenates_medium_and_expert():
    cfg = cfg_for("dataset=hopper-medium-expert-b")
    assert [s.d4rl_file for s in cfg.dataset.sources] == ["hopper_medium-v2.hdf5", "hopper_expert-v2.hdf5"]


def test_groups_and_command_line_compose():
    assert cfg_for("dataset=hopper-medium-replay", "max_latent_action=mla3").policy.max_latent_action == 3.0
    assert cfg_for("dataset=hopper-medium-replay", "network=paper").cvae.hidden == [750, 750]
    assert cfg_for("perturbation=eps0.05").perturbation.epsilon == 0.05
    assert cfg_for("perturbation.epsilon=0.2").perturbation.epsilon == 0.2
    assert cfg_for("dataset=walker2d-medium", "policy.max_latent_action=1.5").policy.max_latent_action == 1.5
    assert options("max_latent_action") == ["mla0.5", "mla1", "mla2", "mla3"]
    assert options("perturbation") == ["eps0", "eps0.01", "eps0.05", "eps0.1", "eps0.2", "eps0.5"]
    for opt in options("perturbation"):
        assert cfg_for(f"perturbation={opt}").perturbation.epsilon == float(opt[3:])
    for opt in options("max_latent_action"):
        assert cfg_for(f"max_latent_action={opt}").policy.max_latent_action == float(opt[3:])


def test_network_presets():
    assert cfg_for("network=small").cvae.hidden == [128, 128]
    robot = cfg_for("network=robot")
    assert robot.cvae.hidden == robot.policy.hidden == robot.perturbation.hidden == [64, 64]


def test_robot_experiment_matches_appendix():
    cfg = cfg_for("dataset=my-robot-task", "dataset.path=/x.hdf5", "experiment=robot")
    assert cfg.policy.lmbda == 0.75 and cfg.policy.batch_size == 256 and cfg.cvae.batch_size == 256
    assert cfg.cvae.steps == 15000 and cfg.policy.max_latent_action == 2.0
    assert (cfg.policy.actor_lr, cfg.policy.critic_lr, cfg.cvae.lr) == (3e-4, 3e-4, 1e-4)
    assert cfg.cvae.hidden == cfg.policy.hidden == [64, 64]
    assert cfg.dataset.env_id is None


def test_original_code_preset_changes_only_what_the_code_ran_differently():
    paper = cfg_for("dataset=hopper-medium")
    code = cfg_for("dataset=hopper-medium", "experiment=original-code")
    assert paper.policy.lmbda == 1.0 and code.policy.lmbda == 0.75 and code.eval.every == 1000
    code.policy.lmbda, code.eval.every = paper.policy.lmbda, paper.eval.every
    assert code == paper


RANGE_ERRORS = [
    ("policy.max_latent_action=0", "policy.max_latent_action"),
    ("policy.max_latent_action=-1", "policy.max_latent_action"),
    ("perturbation.epsilon=-0.1", "perturbation.epsilon"),
    ("policy.lmbda=1.5", "policy.lmbda"),
    ("policy.steps=-1", "policy.steps"),
    ("cvae.steps=-5", "cvae.steps"),
    ("cvae.batch_size=0", "cvae.batch_size"),
    ("policy.tau=0", "policy.tau"),
    ("cvae.hidden=[]", "cvae.hidden"),
    ("device=tpu", "device"),
    ("dataset.transitions=sarsa", "dataset.transitions"),
    ("cvae.latent_dim=0", "cvae.latent_dim"),
    ("cvae.impl=slow", "cvae.impl"),
    ("policy.impl=slow", "policy.impl"),
    ("policy.precision=fp16", "policy.precision"),
    ("eval.every=0", "eval.every"),
    ("dataset.max_action=0", "dataset.max_action"),
]
TYPE_ERRORS = [
    ("policy.steps=1.5", "policy.steps"),
    ("policy.steps=abc", "policy.steps"),
    ("flush_denormals=sometimes", "flush_denormals"),
    ("policy.tau=fast", "policy.tau"),
    ("cvae.hidden=64", "cvae.hidden"),
    ("dataset.max_episode_steps=lots", "dataset.max_episode_steps"),
]


@pytest.mark.parametrize("override,key", RANGE_ERRORS)
def test_invalid_settings_name_the_key(override, key):
    for check in (lambda: validate(cfg_for(override)), lambda: check_overrides([override])):
        with pytest.raises(SettingError) as e:
            check()
        assert f"'{key}'" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("override,key", TYPE_ERRORS)
def test_wrong_types_are_refused_at_composition(override, key):
    with pytest.raises(SettingError, match=f"^setting '{key}' must be ") as e:
        check_overrides([override])
    assert "\n" not in str(e.value)
    with pytest.raises(Exception) as composed:  # Hydra itself refuses it too (the schema's types)
        cfg_for(override)
    assert composition_error(composed.value).startswith(f"setting '{key}' must be ")


def test_the_schema_is_every_key_and_documents_each():
    for overrides in ([], ["dataset=hopper-medium-expert-b"], ["experiment=quickstart"]):
        cfg = cfg_for(*overrides)

        def keys(node, prefix=""):
            for k, v in node.items():
                key = f"{prefix}{k}"
                yield key
                if isinstance(v, dict):
                    yield from keys(v, f"{key}.")
                elif isinstance(v, list) and v and isinstance(v[0], dict):
                    for i, item in enumerate(v):
                        yield from keys(item, f"{key}.{i}.")

        for key in keys(OmegaConf.to_container(cfg, resolve=False)):
            assert setting_for(key) is not None, key
        validate(cfg)
    for key, s in SETTINGS.items():
        assert s.doc.strip() and "\n" not in s.doc, f"{key} has no doc line"
    assert {s.key for s in SETTINGS.values() if "." not in s.key} == {f.name for f in fields(Config)}


def test_defaults_live_in_the_schema_only():
    root = OmegaConf.to_container(OmegaConf.load(CONF / "config.yaml"))
    assert set(root) == {"defaults", "hydra", "cvae_cache_dir", "data_dir"}  # groups, Hydra, interpolations
    assert root["defaults"][0] == "plas_schema"
    cfg = cfg_for()
    assert cfg.cvae.lr == CVAEConfig().lr and cfg.policy.tau == PolicyConfig().tau
    assert cfg.perturbation.epsilon == PerturbationConfig().epsilon and cfg.eval.every == EvalConfig().every


def test_validate_refuses_keys_the_schema_lacks():
    with pytest.raises(SettingError) as e:  # Hydra adds a `+key` however the schema reads
        validate(cfg_for("+policy.max_latnt_action=1"))
    assert str(e.value) == ("unknown setting 'policy.max_latnt_action' "
                            "(did you mean 'policy.max_latent_action'?)")
    cfg = cfg_for("dataset=hopper-medium-expert-b")
    cfg.dataset.sources[0] = {"name": "a", "pth": "/x.hdf5"}
    with pytest.raises(SettingError,
                       match=r"'dataset.sources.0.pth' \(did you mean 'dataset.sources.0.path'"):
        validate(cfg)


def test_sweep_and_hydra_overrides_pass_the_checks():
    check_overrides(["+sweep=figure6", "seed=0,1,2", "policy.max_latent_action=choice(0.5,1)",
                     "policy.max_latent_action=interval(0.25,3.0)", "dataset=glob(hopper-*)",
                     "dataset=hopper-medium,walker2d-medium", "max_latent_action=mla0.5,mla1",
                     "hydra/launcher=list", "hydra.sweeper.n_trials=3", "+hydra.launcher.x=1",
                     "dataset.path=${data_dir}/x.hdf5", "dataset.generate.collect.agent.net_arch=[8,8]",
                     "experiment=null", "cvae.latent_dim=null", "seed=range(0,3)",
                     "policy.tau=0.5,2"])  # a sweep's value out of range fails its own job, not the sweep
    for bad, line in [
        ("seed=0,1,x", "setting 'seed' must be an integer, got 'x'"),
        ("+sweep=figure66", "unknown sweep 'figure66' (did you mean 'figure6'?)"),
        ("network=big", "unknown network 'big' (options: by-size, paper, robot, small)"),
        ("datset=hopper-medium", "unknown setting 'datset' (did you mean 'dataset'?)"),
        ("dataset.generate={levl: random}",
         "unknown setting 'dataset.generate.levl' (did you mean 'dataset.generate.level'?)"),
    ]:
        with pytest.raises(SettingError) as e:
            check_overrides([bad])
        assert str(e.value) == line


def test_plas_batched_checks_its_overrides_and_members(tmp_path, capsys):
    out = str(tmp_path / "out")
    for argv, line in [
        (["--members", "policy.max_latnt_action=1,2", "--out", out],
         "plas-batched: error: unknown setting 'policy.max_latnt_action' (did you mean "
         "'policy.max_latent_action'?)"),
        (["--members", "seed=0,1", "--out", out, "policy.tauu=0.1"],
         "plas-batched: error: unknown setting 'policy.tauu' (did you mean 'policy.tau'?)"),
        (["--members", "policy.max_latent_action=1,-2", "--out", out],
         "plas-batched: error: setting 'policy.max_latent_action' must be > 0, got -2"),
    ]:
        with pytest.raises(SystemExit) as e:
            plas_batched(argv)
        assert e.value.code == 2 and capsys.readouterr().err.strip() == line
    assert not list(tmp_path.iterdir())


NEAR_MISS = ("plas: error: unknown setting 'policy.max_latnt_action' "
             "(did you mean 'policy.max_latent_action'?)")


@pytest.mark.parametrize("args,line", [
    (["policy.max_latnt_action=1"], NEAR_MISS),
    (["+policy.max_latnt_action=1"], NEAR_MISS),
    (["policy.steps=abc"], "plas: error: setting 'policy.steps' must be an integer, got 'abc'"),
    (["policy.tau=2"], "plas: error: setting 'policy.tau' must be in (0, 1], got 2"),
    (["dataset=nope"], "plas: error: unknown dataset 'nope' ("),
    (["policy.steps=[1,2"], "plas: error: cannot parse override 'policy.steps=[1,2': "),
    (["+seed=3"], "plas: error: Could not append to config. An item is already at 'seed'"),  # Hydra's own
    (["-m", "seed=0,x"], "plas: error: setting 'seed' must be an integer, got 'x'"),
])
def test_plas_refuses_bad_overrides_in_one_line_and_writes_nothing(tmp_path, plas_env, args, line):
    run = tmp_path / "run"
    r = subprocess.run([*PLAS, *args, f"hydra.run.dir={run}", f"hydra.sweep.dir={run}"], capture_output=True,
                       text=True, env=plas_env, cwd=tmp_path, timeout=120)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith(line), r.stderr
    if not line.endswith(("(", ": ", "'seed'")):
        assert r.stderr.strip() == line
    assert not list(tmp_path.iterdir())  # no run directory, no cache, no dataset
