"""Checks of the composed settings before anything is trained or written; each failure is one clear line."""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf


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
