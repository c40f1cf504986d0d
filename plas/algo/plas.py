"""PLAS, the maths: the CVAE loss, the critic target, the actor loss, Polyak averaging, one update per phase.

This is the readable reference (`cvae.impl=reference`, `policy.impl=reference`). The default fast trainers in
`plas.algo.fast` compute the same losses and updates by hand and are tested against these.

Phase 1 fits a conditional VAE to the dataset's (s, a) pairs and is then frozen. Phase 2 learns a
deterministic policy in its latent space: z = max_latent_action * tanh(MLP(s)), decoded into an action by the
frozen decoder, optionally nudged by a perturbation layer (epsilon > 0, "Latent+P"), and trained against twin
critics as in TD3/BCQ. Names follow the paper and the BCQ/PLAS code (`lmbda`, `not_done`, `max_latent_action`,
`phi` -> epsilon). Updates take a batch and return a dict of detached scalar tensors: no I/O and no host sync
here, so the training loop decides when to turn them into floats.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import nn

from plas.algo.networks import CVAE, Critic, LatentActor, LatentPolicy, Perturbation, freeze
from plas.algo.precision import precision_mode
from plas.data.batch import Batch

if TYPE_CHECKING:  # the settings' types, for readers: plain attribute access is all that is used
    from plas.config import CVAEConfig, PerturbationConfig, PolicyConfig


def make_adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel where torch has one for the device (same maths, far fewer launches)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)


def cvae_loss(recon: torch.Tensor, action: torch.Tensor, mean: torch.Tensor, std: torch.Tensor,
              kl_weight: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """MSE(recon, a) + kl_weight * KL(q(z|s,a) || N(0, I)), the KL averaged over batch and latent dims."""
    recon_loss = F.mse_loss(recon, action)
    kl = (-0.5 * (1 + torch.log(std.pow(2)) - mean.pow(2) - std.pow(2))).mean()
    return recon_loss + kl_weight * kl, recon_loss, kl


def critic_target(reward: torch.Tensor, not_done: torch.Tensor, q1: torch.Tensor, q2: torch.Tensor,
                  discount: float, lmbda: float) -> torch.Tensor:
    """y = r + not_done * discount * (lmbda * min(Q1', Q2') + (1 - lmbda) * max(Q1', Q2'))."""
    q = lmbda * torch.min(q1, q2) + (1.0 - lmbda) * torch.max(q1, q2)
    return reward + not_done * discount * q


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) * target + tau * source, for every parameter."""
    for target_param, param in zip(target.parameters(), source.parameters(), strict=True):
        target_param.lerp_(param, tau)


def state_tensors(modules: dict[str, nn.Module],
                  optimisers: dict[str, torch.optim.Optimizer]) -> dict[str, torch.Tensor]:
    """Every parameter of the modules and every floating-point state of the optimisers, by name
    ('critic.weights.0', 'critic optimiser exp_avg_sq of critic.weights.0'): what the training loop's
    divergence check looks at."""
    out: dict[str, torch.Tensor] = {}
    names: dict[int, str] = {}
    for prefix, module in modules.items():
        for name, param in module.named_parameters(prefix=prefix):
            out[name] = param.detach()
            names.setdefault(id(param), name)
    for label, optim in optimisers.items():
        for param, state in optim.state.items():
            for key, value in state.items():
                # every floating-point tensor but Adam's step (a scalar)
                if torch.is_tensor(value) and value.is_floating_point() and value.dim() > 0:
                    out[f"{label} {key} of {names.get(id(param), tuple(param.shape))}"] = value
    return out


def metrics(**values: torch.Tensor) -> dict[str, torch.Tensor]:
    """`train/<name>` -> the value, detached and in float32 whatever the step's precision."""
    return {f"train/{name}": value.detach().float() for name, value in values.items()}


class CVAETrainer:
    """Phase 1: fit the CVAE to the dataset's (s, a) pairs (settings: `cvae.lr`, `cvae.kl_weight`,
    `cvae.precision`)."""

    def __init__(self, cvae: CVAE, settings: CVAEConfig):
        self.cvae = cvae
        self.kl_weight = settings.kl_weight
        self.precision = settings.precision
        self.params = list(cvae.parameters())
        self.optim = make_adam(self.params, settings.lr)

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        with precision_mode(self.precision, batch.state.device):
            # Variational auto-encoder training: reconstruct a from (s, z), z ~ q(z | s, a) drawn by the
            # reparameterisation trick; MSE + weighted KL
            recon, mean, std = self.cvae(batch.state, batch.action)
            loss, recon_loss, kl = cvae_loss(recon, batch.action, mean, std, self.kl_weight)
            self.optim.zero_grad(set_to_none=True)
            loss.backward()
            self.optim.step()
        return metrics(cvae_loss=loss, recon_loss=recon_loss, kl=kl)

    def named_tensors(self) -> dict[str, torch.Tensor]:
        return state_tensors({"cvae": self.cvae}, {"cvae optimiser": self.optim})

    def state_dict(self) -> dict:
        return {"cvae": self.cvae.state_dict(), "optim": self.optim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.cvae.load_state_dict(state["cvae"])
        self.optim.load_state_dict(state["optim"])


class PolicyTrainer:
    """Phase 2: the latent policy (+ perturbation layer when epsilon > 0) and twin critics on a frozen CVAE
    (settings: `policy.*`, `perturbation.*`)."""

    def __init__(self, cvae: CVAE, state_dim: int, action_dim: int, policy: PolicyConfig,
                 perturbation: PerturbationConfig):
        self.cvae = freeze(cvae)
        device = next(cvae.parameters()).device
        actor = LatentActor(state_dim, cvae.latent_dim, policy.hidden, policy.max_latent_action).to(device)
        perturb = None
        if perturbation.epsilon > 0:
            perturb = Perturbation(state_dim, action_dim, perturbation.hidden, perturbation.epsilon,
                                   cvae.max_action).to(device)
        self.policy = LatentPolicy(actor, cvae, perturb)
        # exact copies at the start, acting through the same frozen decoder
        self.policy_target = LatentPolicy(copy.deepcopy(actor), cvae, copy.deepcopy(perturb))
        self.critic = Critic(state_dim, action_dim, policy.hidden).to(device)
        self.critic_target = copy.deepcopy(self.critic)
        for target in (self.policy_target, self.critic_target):
            for p in target.parameters():
                p.requires_grad_(False)
        self.actor_params = list(self.policy.parameters())  # actor + perturbation, never the decoder
        self.actor_optim = make_adam(self.actor_params, policy.actor_lr)
        self.critic_optim = make_adam(self.critic.parameters(), policy.critic_lr)
        self.discount, self.tau, self.lmbda = policy.discount, policy.tau, policy.lmbda
        self.precision = policy.precision

    def critic_loss(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """(MSE(Q1, y) + MSE(Q2, y), Q1) with y = r + not_done * discount * the soft-clipped double Q of the
        target critics at the target policy's action."""
        with torch.no_grad():
            next_action = self.policy_target(batch.next_state)
            target_q1, target_q2 = self.critic_target(batch.next_state, next_action)
            target_q = critic_target(batch.reward, batch.not_done, target_q1, target_q2, self.discount,
                                     self.lmbda)
        current_q1, current_q2 = self.critic(batch.state, batch.action)
        return F.mse_loss(current_q1, target_q) + F.mse_loss(current_q2, target_q), current_q1

    def actor_loss(self, batch: Batch) -> torch.Tensor:
        """-Q1(s, pi(s)): the gradient flows through the critic and the frozen decoder into the latent
        actor."""
        return -self.critic.q1(batch.state, self.policy(batch.state)).mean()

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        with precision_mode(self.precision, batch.state.device):
            # Critic training
            critic_loss, current_q1 = self.critic_loss(batch)
            self.critic_optim.zero_grad(set_to_none=True)
            critic_loss.backward()
            self.critic_optim.step()

            # Latent actor (and perturbation layer) training, against the critic just updated
            actor_loss = self.actor_loss(batch)
            self.actor_optim.zero_grad(set_to_none=True)
            actor_loss.backward(inputs=self.actor_params)  # only the actor's leaves get gradients
            self.actor_optim.step()

            # Update the target networks
            polyak_update(self.critic_target, self.critic, self.tau)
            polyak_update(self.policy_target, self.policy, self.tau)
        return metrics(critic_loss=critic_loss, actor_loss=actor_loss, q1_mean=current_q1.mean())

    def named_tensors(self) -> dict[str, torch.Tensor]:
        """The networks, their targets, the optimisers' states and the frozen decoder they act through."""
        return state_tensors({"policy": self.policy, "policy_target": self.policy_target,
                              "critic": self.critic, "critic_target": self.critic_target, "cvae": self.cvae},
                             {"actor optimiser": self.actor_optim, "critic optimiser": self.critic_optim})

    def state_dict(self) -> dict:
        return {"policy": self.policy.state_dict(), "policy_target": self.policy_target.state_dict(),
                "critic": self.critic.state_dict(), "critic_target": self.critic_target.state_dict(),
                "actor_optim": self.actor_optim.state_dict(), "critic_optim": self.critic_optim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.policy.load_state_dict(state["policy"])
        self.policy_target.load_state_dict(state["policy_target"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
