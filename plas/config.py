"""The settings: where the config tree lives, composing it outside an app, and the checks of a composed config
before anything is trained or written (each failure is one clear line)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, OmegaConf

CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")


@dataclass
class CVAEConfig:
    """Phase 1: the conditional VAE of the behaviour policy."""

    hidden: list[int] = field(default_factory=lambda: [750, 750])
    """hidden layer sizes of the encoder and of the decoder (set by the network group)"""
    lr: float = 1e-4
    """Adam learning rate"""
    steps: int = 500_000
    """gradient steps"""
    batch_size: int = 100
    """transitions per gradient step"""
    kl_weight: float = 0.5
    """weight of KL(q(z | s, a) || N(0, I)) against the reconstruction MSE"""
    latent_dim: int | None = None
    """latent size; null = 2 x the action size (the BCQ/PLAS choice)"""
    precision: str = "fp32"
    """fp32 | bf16 (opt-in bf16 matmuls with fp32 weights, optimiser states and losses)"""
    impl: str = "fast"
    """fast (hand-written forward/backward, plas.algo.fast) | reference (the readable plas.algo.plas)"""


@dataclass
class PolicyConfig:
    """Phase 2: the latent actor and the twin critics."""

    hidden: list[int] = field(default_factory=lambda: [400, 300])
    """hidden layer sizes of the actor and of each critic (set by the network group)"""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor (and the perturbation layer)"""
    critic_lr: float = 1e-3
    """Adam learning rate of the critics"""
    steps: int = 500_000
    """gradient steps"""
    batch_size: int = 100
    """transitions per gradient step"""
    tau: float = 0.005
    """Polyak rate of the target networks"""
    lmbda: float = 1.0
    """weight of min(Q1', Q2') against max in the critic target; 1 = clipped double Q (the paper's MuJoCo runs)"""
    discount: float = 0.99
    """discount factor"""
    max_latent_action: float = 2.0
    """bound of the latent action: z = max_latent_action * tanh(MLP(s)) (set by the max_latent_action group)"""
    precision: str = "fp32"
    """fp32 | bf16 (opt-in bf16 matmuls with fp32 weights, optimiser states and losses)"""
    impl: str = "fast"
    """fast (hand-written forward/backward, plas.algo.fast) | reference (the readable plas.algo.plas)"""


@dataclass
class PerturbationConfig:
    """The optional perturbation layer (Latent+P): xi = epsilon * tanh(MLP(s, a))."""

    epsilon: float = 0.0
    """bound of the perturbation; 0 = no perturbation layer (Latent) (set by the perturbation group)"""
    hidden: list[int] = field(default_factory=lambda: [400, 300])
    """hidden layer sizes (set by the network group)"""


def config_context():
    """Hydra initialised on conf/ for a block of several `compose` calls outside an app."""
    return initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3")


def compose(overrides: list[str] = (), config_name: str = "config", return_hydra_config: bool = False) -> DictConfig:
    """The config `plas OVERRIDES` would run with, composed outside a Hydra app (tests, plas-batched, sweeps)."""
    if GlobalHydra.instance().is_initialized():  # inside an app or another initialize: reuse its search path
        return hydra_compose(config_name, overrides=list(overrides), return_hydra_config=return_hydra_config)
    with config_context():
        return hydra_compose(config_name, overrides=list(overrides), return_hydra_config=return_hydra_config)


class SettingError(ValueError):
    """An invalid setting; the message names the key."""


def _num(cfg: DictConfig, key: str):
    parent, _, leaf = key.rpartition(".")
    node = OmegaConf.select(cfg, parent) if parent else cfg
    if not isinstance(node, DictConfig) or leaf not in node or OmegaConf.is_missing(node, leaf):
        raise SettingError(f"setting '{key}' is missing (set it with {key}=...)")
    return node[leaf]


def _hidden(cfg: DictConfig, key: str) -> None:
    value = _num(cfg, key)
    if not (OmegaConf.is_list(value) and len(value) >= 1 and all(isinstance(h, int) and h > 0 for h in value)):
        raise SettingError(f"setting '{key}' must be a non-empty list of positive integers, got {value}")


def validate(cfg: DictConfig) -> None:
    """Raise SettingError for the first invalid setting."""
    checks = [
        ("policy.max_latent_action", lambda v: v > 0, "must be > 0"),
        ("perturbation.epsilon", lambda v: v >= 0, "must be >= 0 (0 disables the perturbation layer)"),
        ("policy.lmbda", lambda v: 0 <= v <= 1, "must be in [0, 1]"),
        ("policy.tau", lambda v: 0 < v <= 1, "must be in (0, 1]"),
        ("policy.discount", lambda v: 0 <= v <= 1, "must be in [0, 1]"),
        ("policy.actor_lr", lambda v: v > 0, "must be > 0"),
        ("policy.critic_lr", lambda v: v > 0, "must be > 0"),
        ("cvae.lr", lambda v: v > 0, "must be > 0"),
        ("cvae.kl_weight", lambda v: v >= 0, "must be >= 0"),
        ("cvae.steps", lambda v: v >= 0, "must be >= 0"),
        ("policy.steps", lambda v: v >= 0, "must be >= 0"),
        ("cvae.batch_size", lambda v: v >= 1, "must be >= 1"),
        ("policy.batch_size", lambda v: v >= 1, "must be >= 1"),
        ("eval.every", lambda v: v >= 1, "must be >= 1"),
        ("eval.episodes", lambda v: v >= 0, "must be >= 0"),
        ("eval.last_k", lambda v: v >= 1, "must be >= 1"),
        ("log.every", lambda v: v >= 1, "must be >= 1"),
        ("checkpoint.every", lambda v: v >= 1, "must be >= 1"),
        ("dataset.max_action", lambda v: v > 0, "must be > 0"),
    ]
    integer_keys = {"cvae.steps", "policy.steps", "cvae.batch_size", "policy.batch_size", "eval.every",
                    "eval.episodes", "eval.last_k", "log.every", "checkpoint.every"}
    for key, ok, rule in checks:
        value = _num(cfg, key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SettingError(f"setting '{key}' must be a number, got {value!r}")
        if key in integer_keys and not isinstance(value, int):
            raise SettingError(f"setting '{key}' must be an integer, got {value!r}")
        if not ok(value):
            raise SettingError(f"setting '{key}' {rule}, got {value}")
    for key in ("cvae.hidden", "policy.hidden", "perturbation.hidden"):
        _hidden(cfg, key)
    latent = cfg.cvae.latent_dim
    if latent is not None and (not isinstance(latent, int) or latent < 1):
        raise SettingError(f"setting 'cvae.latent_dim' must be null or a positive integer, got {latent}")
    if cfg.device not in ("auto", "cpu", "cuda") and not str(cfg.device).startswith("cuda:"):
        raise SettingError(f"setting 'device' must be auto, cpu or cuda, got {cfg.device!r}")
    if not isinstance(cfg.flush_denormals, bool):
        raise SettingError(f"setting 'flush_denormals' must be true or false, got {cfg.flush_denormals!r}")
    for key in ("cvae.precision", "policy.precision"):
        if _num(cfg, key) not in ("fp32", "bf16"):
            raise SettingError(f"setting '{key}' must be fp32 or bf16, got {_num(cfg, key)!r}")
    if cfg.dataset.transitions not in ("qlearning", "next_observations"):
        raise SettingError("setting 'dataset.transitions' must be qlearning or next_observations, "
                           f"got {cfg.dataset.transitions!r}")
    if not cfg.dataset.name:
        raise SettingError("setting 'dataset.name' is empty")
    ref = (cfg.dataset.ref_min_score, cfg.dataset.ref_max_score)
    if (ref[0] is None) != (ref[1] is None) or (ref[0] is not None and not ref[1] > ref[0]):
        raise SettingError("settings 'dataset.ref_min_score' and 'dataset.ref_max_score' must both be null, "
                           f"or numbers with max > min; got {ref}")
