"""PLAS's networks: the CVAE of the behaviour policy, the latent actor, the perturbation layer, the twin critics.

Plain `torch.nn` modules; the updates that train them are in `plas.algo.plas`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

Layer = tuple[torch.Tensor, torch.Tensor]  # (weight, bias) of one linear layer


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_dim, h), nn.ReLU()]
        in_dim = h
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


def linear(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    if w.dim() == 3:
        return torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
    if x.dim() == 3:
        return torch.addmm(b, x.reshape(-1, x.shape[-1]), w.t()).view(*x.shape[:-1], w.shape[0])
    return torch.addmm(b, x, w.t())


def mlp_apply(x: torch.Tensor, layers: Sequence[Layer]) -> torch.Tensor:
    """Output (before any squashing) of a ReLU MLP; differentiable (used by the autograd paths)."""
    for i, (w, b) in enumerate(layers):
        x = linear(x, w, b)
        if i < len(layers) - 1:
            x = F.relu(x)
    return x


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


class DecoderPolicy(nn.Module):
    """The decoder alone at the prior's mean, s -> decode(s, z = 0): the policy PLAS starts from (a latent actor
    whose output is 0), and a behaviour-cloning baseline of the CVAE."""

    def __init__(self, decoder: CVAE):
        super().__init__()
        self.decoder = decoder

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        z = state.new_zeros(state.shape[0], self.decoder.latent_dim)
        return self.decoder.decode(state, z)


class TwinCritic(nn.Module):
    """Two Q-networks Q1, Q2(s, a) held as one ensemble: every layer's weights are stacked (2, out, in), so
    both heads run as one batched matmul (torch.baddbmm) instead of two chains of small kernels.

    Initialised exactly as two separate `mlp`s would be (same draws, same order); `q1(sa)` / `q2(sa)` are
    the single heads.
    """

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int]):
        super().__init__()
        heads = [mlp(state_dim + action_dim, hidden, 1) for _ in range(2)]
        linears = [[m for m in h if isinstance(m, nn.Linear)] for h in heads]
        self.weights = nn.ParameterList(
            [nn.Parameter(torch.stack([a.weight.data, b.weight.data])) for a, b in zip(*linears, strict=True)])
        self.biases = nn.ParameterList(
            [nn.Parameter(torch.stack([a.bias.data, b.bias.data])) for a, b in zip(*linears, strict=True)])

    def layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        return list(zip(self.weights, self.biases, strict=True))

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sa = torch.cat([state, action], dim=1)
        q = mlp_apply(sa.expand(2, *sa.shape), self.layers())
        return q[0], q[1]

    def _head(self, sa: torch.Tensor, i: int) -> torch.Tensor:
        return mlp_apply(sa, [(w[i], b[i]) for w, b in self.layers()])

    def q1(self, sa: torch.Tensor) -> torch.Tensor:
        return self._head(sa, 0)

    def q2(self, sa: torch.Tensor) -> torch.Tensor:
        return self._head(sa, 1)

    def q1_value(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.q1(torch.cat([state, action], dim=1))


def freeze(module: nn.Module) -> nn.Module:
    for p in module.parameters():
        p.requires_grad_(False)
    module.eval()
    return module


def linear_layers(module: nn.Module) -> list[Layer]:
    return [(m.weight, m.bias) for m in module.modules() if isinstance(m, nn.Linear)]
