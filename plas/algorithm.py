"""PLAS's networks and updates: a CVAE of the behaviour policy, then a latent policy (+ optional perturbation).

Names follow the paper and the BCQ/PLAS code (`lmbda`, `not_done`, `max_latent_action`, `phi` -> epsilon).
Updates take a batch and return a dict of detached scalar tensors: no I/O and no host sync here, so the
training loop decides when to turn them into floats (see `plas.runner`).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn


class Batch(NamedTuple):
    state: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor  # (B, 1)
    next_state: torch.Tensor
    not_done: torch.Tensor  # (B, 1)


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_dim, h), nn.ReLU()]
        in_dim = h
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


def make_adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel where torch has one for the device (same maths, far fewer launches)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)


class CVAE(nn.Module):
    """Conditional VAE of the behaviour policy: q(z | s, a) and a tanh-bounded decoder p(a | s, z)."""

    LOG_STD_MIN, LOG_STD_MAX = -4.0, 15.0

    def __init__(self, state_dim: int, action_dim: int, latent_dim: int, hidden: Sequence[int],
                 max_action: float):
        super().__init__()
        self.latent_dim = latent_dim
        self.max_action = float(max_action)
        self.encoder = mlp(state_dim + action_dim, hidden[:-1], hidden[-1])
        self.mean = nn.Linear(hidden[-1], latent_dim)
        self.log_std = nn.Linear(hidden[-1], latent_dim)
        self.decoder = mlp(state_dim + latent_dim, hidden, action_dim)

    def encode(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = F.relu(self.encoder(torch.cat([state, action], dim=1)))
        mean = self.mean(h)
        log_std = self.log_std(h).clamp(self.LOG_STD_MIN, self.LOG_STD_MAX)
        return mean, log_std.exp()

    def decode(self, state: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        # The tanh keeps every decoded action inside the action box.
        return self.max_action * torch.tanh(self.decoder(torch.cat([state, z], dim=1)))

    def forward(self, state: torch.Tensor, action: torch.Tensor, noise: torch.Tensor | None = None):
        mean, std = self.encode(state, action)
        if noise is None:
            noise = torch.randn_like(std)
        z = mean + std * noise
        return self.decode(state, z), mean, std


def cvae_loss(recon: torch.Tensor, action: torch.Tensor, mean: torch.Tensor, std: torch.Tensor,
              kl_weight: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """MSE(recon, a) + kl_weight * KL(q(z|s,a) || N(0, I)), the KL averaged over batch and latent dims."""
    recon_loss = F.mse_loss(recon, action)
    kl = (-0.5 * (1 + torch.log(std.pow(2)) - mean.pow(2) - std.pow(2))).mean()
    return recon_loss + kl_weight * kl, recon_loss, kl


class LatentActor(nn.Module):
    """Deterministic policy in latent space: z = max_latent_action * tanh(MLP(s))."""

    def __init__(self, state_dim: int, latent_dim: int, hidden: Sequence[int], max_latent_action: float):
        super().__init__()
        self.net = mlp(state_dim, hidden, latent_dim)
        self.max_latent_action = float(max_latent_action)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.max_latent_action * torch.tanh(self.net(state))


class Perturbation(nn.Module):
    """xi = epsilon * tanh(MLP(s, a)); the final action is clip(a + xi, -max_action, max_action)."""

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int], epsilon: float,
                 max_action: float):
        super().__init__()
        self.net = mlp(state_dim + action_dim, hidden, action_dim)
        self.epsilon = float(epsilon)
        self.max_action = float(max_action)

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        xi = self.epsilon * torch.tanh(self.net(torch.cat([state, action], dim=1)))
        return (action + xi).clamp(-self.max_action, self.max_action)


class LatentPolicy(nn.Module):
    """Latent actor + frozen decoder (+ perturbation layer when epsilon > 0): s -> action in the box.

    The decoder is held by reference, not copied: it is frozen, so the policy and its target share it.
    """

    def __init__(self, actor: LatentActor, decoder: CVAE, perturbation: Perturbation | None):
        super().__init__()
        self.actor = actor
        self.perturbation = perturbation
        object.__setattr__(self, "_cvae", decoder)  # not a submodule: excluded from state_dict/params

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.act(state)[0]

    def act(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(final action, decoded action, latent z)."""
        z = self.actor(state)
        decoded = self._cvae.decode(state, z)
        final = decoded if self.perturbation is None else self.perturbation(state, decoded)
        return final, decoded, z


class TwinCritic(nn.Module):
    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int]):
        super().__init__()
        self.q1 = mlp(state_dim + action_dim, hidden, 1)
        self.q2 = mlp(state_dim + action_dim, hidden, 1)

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sa = torch.cat([state, action], dim=1)
        return self.q1(sa), self.q2(sa)

    def q1_value(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.q1(torch.cat([state, action], dim=1))


def freeze(module: nn.Module) -> nn.Module:
    for p in module.parameters():
        p.requires_grad_(False)
    module.eval()
    return module


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) * target + tau * source, for every parameter."""
    t_params = list(target.parameters())
    s_params = list(source.parameters())
    torch._foreach_lerp_(t_params, s_params, tau)


def critic_target(reward: torch.Tensor, not_done: torch.Tensor, q1: torch.Tensor, q2: torch.Tensor,
                  discount: float, lmbda: float) -> torch.Tensor:
    """y = r + not_done * discount * (lmbda * min(Q1', Q2') + (1 - lmbda) * max(Q1', Q2'))."""
    q = lmbda * torch.min(q1, q2) + (1.0 - lmbda) * torch.max(q1, q2)
    return reward + not_done * discount * q


class CVAETrainer:
    """Phase 1: fit the CVAE to (s, a) pairs of the dataset."""

    def __init__(self, cvae: CVAE, lr: float, kl_weight: float):
        self.cvae = cvae
        self.kl_weight = float(kl_weight)
        self.optim = make_adam(cvae.parameters(), lr)

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        recon, mean, std = self.cvae(batch.state, batch.action)
        loss, recon_loss, kl = cvae_loss(recon, batch.action, mean, std, self.kl_weight)
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        return {"train/cvae_loss": loss.detach(), "train/recon_loss": recon_loss.detach(),
                "train/kl": kl.detach()}

    def state_dict(self) -> dict:
        return {"cvae": self.cvae.state_dict(), "optim": self.optim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.cvae.load_state_dict(state["cvae"])
        self.optim.load_state_dict(state["optim"])


class PolicyTrainer:
    """Phase 2: latent policy (+ perturbation) and twin critics on top of a frozen CVAE."""

    def __init__(self, cvae: CVAE, state_dim: int, action_dim: int, *, hidden: Sequence[int],
                 perturbation_hidden: Sequence[int], max_latent_action: float, epsilon: float,
                 actor_lr: float, critic_lr: float, discount: float, tau: float, lmbda: float):
        self.cvae = freeze(cvae)
        device = next(cvae.parameters()).device
        actor = LatentActor(state_dim, cvae.latent_dim, hidden, max_latent_action)
        perturbation = (Perturbation(state_dim, action_dim, perturbation_hidden, epsilon, cvae.max_action)
                        if epsilon > 0 else None)
        self.policy = LatentPolicy(actor, cvae, perturbation).to(device)
        self.policy_target = copy.deepcopy(self.policy)  # exact copy at start
        object.__setattr__(self.policy_target, "_cvae", cvae)  # share the one frozen decoder
        self.critic = TwinCritic(state_dim, action_dim, hidden).to(device)
        self.critic_target = copy.deepcopy(self.critic)
        for target in (self.policy_target, self.critic_target):
            for p in target.parameters():
                p.requires_grad_(False)
        self.actor_params = list(self.policy.parameters())  # actor + perturbation, never the decoder
        self.actor_optim = make_adam(self.actor_params, actor_lr)
        self.critic_optim = make_adam(self.critic.parameters(), critic_lr)
        self.discount, self.tau, self.lmbda = float(discount), float(tau), float(lmbda)

    def critic_loss(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            next_action = self.policy_target(batch.next_state)
            tq1, tq2 = self.critic_target(batch.next_state, next_action)
            y = critic_target(batch.reward, batch.not_done, tq1, tq2, self.discount, self.lmbda)
        q1, q2 = self.critic(batch.state, batch.action)
        return F.mse_loss(q1, y) + F.mse_loss(q2, y), q1

    def actor_loss(self, batch: Batch) -> torch.Tensor:
        return -self.critic.q1_value(batch.state, self.policy(batch.state)).mean()

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        critic_loss, q1 = self.critic_loss(batch)
        self.critic_optim.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optim.step()

        actor_loss = self.actor_loss(batch)
        self.actor_optim.zero_grad(set_to_none=True)
        # Gradients flow through the critic and the frozen decoder, but only the actor's leaves get them.
        actor_loss.backward(inputs=self.actor_params)
        self.actor_optim.step()

        polyak_update(self.critic_target, self.critic, self.tau)
        polyak_update(self.policy_target, self.policy, self.tau)
        return {"train/critic_loss": critic_loss.detach(), "train/actor_loss": actor_loss.detach(),
                "train/q1_mean": q1.detach().mean()}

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
