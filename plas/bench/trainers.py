"""The trainers the benchmark measures: built through `plas.algo` from the config dataclasses (whose defaults are
the paper's sizes and values), on Hopper-sized data, and the plain loops in the original code's style."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from plas.algo import make_cvae, make_cvae_trainer, make_policy_trainer
from plas.algo.networks import CVAE
from plas.algo.plas import CVAETrainer, PolicyTrainer, critic_target, cvae_loss
from plas.config import CVAEConfig, PerturbationConfig, PolicyConfig
from plas.data.batch import Batch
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


def policy_trainer(device: torch.device, cvae: CVAE | None = None, epsilon: float | None = None, seed: int = 0,
                   **settings) -> PolicyTrainer:
    """The policy phase's trainer on `cvae` (default: a fresh paper-size one); `settings` override PolicyConfig's
    defaults; `epsilon` and the policy's hidden sizes go to the perturbation layer."""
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
    return cvae, policy_trainer(device, new_cvae(device, CVAEConfig(hidden=TINY)), precision=precision, hidden=TINY)


class PlainCVAE:
    """The original code's CVAE step: plain Adam, no fused kernels."""

    def __init__(self, cvae: CVAE, settings: CVAEConfig | None = None):
        self.cvae = cvae
        self.settings = settings or CVAEConfig()
        self.optim = torch.optim.Adam(cvae.parameters(), lr=self.settings.lr)

    def update(self, b: Batch):
        recon, mean, std = self.cvae(b.state, b.action)
        loss = cvae_loss(recon, b.action, mean, std, self.settings.kl_weight)[0]
        self.optim.zero_grad()
        loss.backward()
        self.optim.step()
        return loss


class PlainPolicy:
    """The original code's policy step: plain Adam, full backward (critic grads too), loop Polyak update; on the
    networks of a trainer."""

    def __init__(self, t: PolicyTrainer, settings: PolicyConfig | None = None):
        self.t = t
        self.s = settings or PolicyConfig()
        self.actor_optim = torch.optim.Adam(t.policy.parameters(), lr=self.s.actor_lr)
        self.critic_optim = torch.optim.Adam(t.critic.parameters(), lr=self.s.critic_lr)

    def update(self, b: Batch):
        t, s = self.t, self.s
        with torch.no_grad():
            tq1, tq2 = t.critic_target(b.next_state, t.policy_target(b.next_state))
            y = critic_target(b.reward, b.not_done, tq1, tq2, s.discount, s.lmbda)
        q1, q2 = t.critic(b.state, b.action)
        critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.critic_optim.zero_grad()
        critic_loss.backward()
        self.critic_optim.step()
        actor_loss = -t.critic.q1_value(b.state, t.policy(b.state)).mean()
        self.actor_optim.zero_grad()
        actor_loss.backward()
        self.actor_optim.step()
        for net, tgt in ((t.critic, t.critic_target), (t.policy, t.policy_target)):
            for p, tp in zip(net.parameters(), tgt.parameters(), strict=True):
                tp.data.copy_(s.tau * p.data + (1 - s.tau) * tp.data)
        return critic_loss
