"""PLAS's networks and updates (`plas.algo.plas` is the maths; `plas.algo.fast` the default implementation).

`make_cvae_trainer` / `make_policy_trainer` build the implementation a run's settings name (`cvae.impl`,
`policy.impl`: `fast` or `reference`) from those settings alone.
"""

from __future__ import annotations

from plas.algo.fast.cvae import FastCVAETrainer
from plas.algo.fast.policy import FastPolicyTrainer
from plas.algo.networks import CVAE
from plas.algo.plas import CVAETrainer, PolicyTrainer

IMPLEMENTATIONS = ("fast", "reference")


def make_cvae(obs_dim: int, action_dim: int, max_action: float, settings) -> CVAE:
    """The CVAE that `settings` (`cfg.cvae`) describe; latent_dim null = 2 x action_dim (BCQ's and PLAS's)."""
    return CVAE(obs_dim, action_dim, settings.latent_dim or 2 * action_dim, settings.hidden, max_action)


def make_cvae_trainer(cvae: CVAE, settings) -> CVAETrainer:
    """`settings` is the `cvae` section of a run's config."""
    return (FastCVAETrainer if settings.impl == "fast" else CVAETrainer)(cvae, settings)


def make_policy_trainer(cvae: CVAE, obs_dim: int, action_dim: int, policy, perturbation) -> PolicyTrainer:
    """`policy` and `perturbation` are those sections of a run's config."""
    cls = FastPolicyTrainer if policy.impl == "fast" else PolicyTrainer
    return cls(cvae, obs_dim, action_dim, policy, perturbation)
