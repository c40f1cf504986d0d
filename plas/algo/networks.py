"""PLAS's networks: the behaviour policy's CVAE, the latent actor, the perturbation layer, the twin critics.

Plain `torch.nn` modules of `nn.Linear` layers, as in the BCQ and PLAS code; the updates that train them are
in `plas.algo.plas`; the fast implementation's layouts (the critics as one stacked ensemble) are in
`plas.algo.fast`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    """Linear, ReLU, ..., Linear: `hidden` gives the hidden widths (any sequence of ints)."""
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_dim, h), nn.ReLU()]
        in_dim = h
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


class CVAE(nn.Module):
    """Conditional VAE of the behaviour policy: q(z | s, a) and a tanh-bounded decoder p(a | s, z)."""

    LOG_STD_MIN, LOG_STD_MAX = -4.0, 15.0

    def __init__(self, state_dim: int, action_dim: int, latent_dim: int, hidden: Sequence[int],
                 max_action: float):
        super().__init__()
        hidden = list(hidden)
        self.latent_dim = latent_dim
        self.max_action = float(max_action)  # the data's action bound may come as a numpy scalar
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


class LatentActor(nn.Module):
    """Deterministic policy in latent space: z = max_latent_action * tanh(MLP(s))."""

    def __init__(self, state_dim: int, latent_dim: int, hidden: Sequence[int], max_latent_action: float):
        super().__init__()
        self.net = mlp(state_dim, hidden, latent_dim)
        self.max_latent_action = max_latent_action

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.max_latent_action * torch.tanh(self.net(state))


class Perturbation(nn.Module):
    """xi = epsilon * tanh(MLP(s, a)); the final action is clip(a + xi, -max_action, max_action)."""

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int], epsilon: float,
                 max_action: float):
        super().__init__()
        self.net = mlp(state_dim + action_dim, hidden, action_dim)
        self.epsilon = epsilon
        self.max_action = float(max_action)

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        xi = self.epsilon * torch.tanh(self.net(torch.cat([state, action], dim=1)))
        return (action + xi).clamp(-self.max_action, self.max_action)


class LatentPolicy(nn.Module):
    """Latent actor + frozen decoder (+ perturbation layer when epsilon > 0): s -> action in the box.

    The policy acts through the CVAE's `decode` without owning the CVAE: `decode` is a bound method, not a
    submodule, so the decoder is in neither the policy's parameters nor its state_dict, and a policy and its
    target built on the same CVAE share the one frozen decoder.
    """

    def __init__(self, actor: LatentActor, cvae: CVAE, perturbation: Perturbation | None):
        super().__init__()
        self.actor = actor
        self.perturbation = perturbation
        self.decode = cvae.decode

    @property
    def cvae(self) -> CVAE:
        """The CVAE whose decoder the policy acts through."""
        return self.decode.__self__

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.act(state)[0]

    def act(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(final action, decoded action, latent z)."""
        z = self.actor(state)
        decoded = self.decode(state, z)
        final = decoded if self.perturbation is None else self.perturbation(state, decoded)
        return final, decoded, z


class DecoderPolicy(nn.Module):
    """The decoder alone at the prior's mean, s -> decode(s, z = 0): the policy PLAS starts from (a latent
    actor whose output is 0), and a behaviour-cloning baseline of the CVAE."""

    def __init__(self, decoder: CVAE):
        super().__init__()
        self.decoder = decoder

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        z = state.new_zeros(state.shape[0], self.decoder.latent_dim)
        return self.decoder.decode(state, z)


class Critic(nn.Module):
    """Twin Q-networks Q1(s, a), Q2(s, a): two separate networks, as in TD3 and BCQ."""

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int]):
        super().__init__()
        self.q1_net = mlp(state_dim + action_dim, hidden, 1)
        self.q2_net = mlp(state_dim + action_dim, hidden, 1)

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sa = torch.cat([state, action], dim=1)
        return self.q1_net(sa), self.q2_net(sa)

    def q1(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.q1_net(torch.cat([state, action], dim=1))


def freeze(module: nn.Module) -> nn.Module:
    for p in module.parameters():
        p.requires_grad_(False)
    module.eval()
    return module
