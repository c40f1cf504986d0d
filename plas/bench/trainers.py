"""The trainers the benchmark measures: built through `plas.algo` from the config dataclasses (whose defaults
are the paper's sizes and values), on Hopper-sized data, and the plain loop (the reference update with the
original code's optimiser)."""

from __future__ import annotations

import torch

from plas.algo import make_cvae, make_cvae_trainer, make_policy_trainer
from plas.algo.networks import CVAE
from plas.algo.plas import CVAETrainer, PolicyTrainer
from plas.config import CVAEConfig, PerturbationConfig, PolicyConfig
from plas.train.speed import ACTION_DIM, STATE_DIM

MAX_ACTION = 1.0  # Hopper's action bound
TINY = [8, 8]  # networks whose kernels are nearly free: a step's time is its Python and dispatch cost


def paper_sizes() -> str:
    return f"CVAE {tuple(CVAEConfig().hidden)}, actor/critic {tuple(PolicyConfig().hidden)}"


def new_cvae(device: torch.device, settings: CVAEConfig) -> CVAE:
    return make_cvae(STATE_DIM, ACTION_DIM, MAX_ACTION, settings).to(device)


def cvae_trainer(device: torch.device, seed: int = 0, **settings) -> CVAETrainer:
    """The CVAE phase's trainer; `settings` override CVAEConfig's defaults (precision="bf16", impl=...)."""
    cfg = CVAEConfig(**settings)
    torch.manual_seed(seed)
    return make_cvae_trainer(new_cvae(device, cfg), cfg)


def policy_trainer(device: torch.device, cvae: CVAE | None = None, epsilon: float | None = None,
                   seed: int = 0, **settings) -> PolicyTrainer:
    """The policy phase's trainer on `cvae` (default: a fresh paper-size one); `settings` override
    PolicyConfig's defaults; `epsilon` and the policy's hidden sizes go to the perturbation layer."""
    cfg = PolicyConfig(**settings)
    pert = PerturbationConfig(hidden=list(cfg.hidden))
    if epsilon is not None:
        pert.epsilon = epsilon
    if cvae is None:
        torch.manual_seed(seed)
        cvae = new_cvae(device, CVAEConfig())
    return make_policy_trainer(cvae, STATE_DIM, ACTION_DIM, cfg, pert)


def tiny_trainers(device: torch.device, precision: str = "fp32") -> tuple[CVAETrainer, PolicyTrainer]:
    """The same two trainers with 8-unit networks."""
    cvae = cvae_trainer(device, precision=precision, hidden=TINY)
    cvae_of_policy = new_cvae(device, CVAEConfig(hidden=TINY))
    policy = policy_trainer(device, cvae_of_policy, precision=precision, hidden=TINY)
    return cvae, policy


def plain_loop(trainer: CVAETrainer | PolicyTrainer) -> CVAETrainer | PolicyTrainer:
    """The benchmark's plain loop: a readable reference trainer (`impl=reference`) with the original code's
    optimiser (torch.optim.Adam's default, not fused) in place of the fused one; the update is the
    reference's own."""
    if isinstance(trainer, PolicyTrainer):
        trainer.actor_optim = _unfused(trainer.actor_optim)
        trainer.critic_optim = _unfused(trainer.critic_optim)
    else:
        trainer.optim = _unfused(trainer.optim)
    return trainer


def _unfused(optim: torch.optim.Adam) -> torch.optim.Adam:
    group = optim.param_groups[0]
    return torch.optim.Adam(group["params"], lr=group["lr"])
