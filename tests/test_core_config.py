"""Config tests: every dataset file and preset composes; the paper's per-dataset defaults hold; bad settings
are refused with one line naming the key."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from plas.config import SettingError, validate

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


@pytest.mark.parametrize("override,key", [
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
    ("policy.steps=1.5", "policy.steps"),
    ("cvae.latent_dim=0", "cvae.latent_dim"),
    ("flush_denormals=sometimes", "flush_denormals"),
])
def test_invalid_settings_name_the_key(override, key):
    with pytest.raises(SettingError) as e:
        validate(cfg_for(override))
    assert f"'{key}'" in str(e.value) and "\n" not in str(e.value)
