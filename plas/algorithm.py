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


class AdamStep:
    """`optim.step()` of a one-group fused Adam, without torch.optim's per-call Python.

    `torch.optim.Adam.step` regroups the tensors by device and dtype, checks its hooks and options and reads
    the state dict on every call: about 0.2 ms here, 4-5% of a paper-size step. This calls the same kernels
    (`_foreach_add_` on the step counters, then `_fused_adam_`) on lists built once, so the update is the
    same to the bit (tested). The optimiser stays the owner of the state: its state_dict / load_state_dict
    are unchanged, and the lists are rebuilt whenever its state tensors or the parameters' `.grad` tensors
    are replaced. Anything else (the first step, which creates the state; options this does not handle;
    no fused kernel) falls back to `optim.step()`.
    """

    def __init__(self, optim: torch.optim.Optimizer):
        self.optim = optim
        self._key: tuple | None = None
        self._lists: tuple | None = None

    def _plain(self) -> bool:
        groups = self.optim.param_groups
        if len(groups) != 1 or not isinstance(self.optim, torch.optim.Adam):
            return False
        g = groups[0]
        return bool(g.get("fused")) and not (g["amsgrad"] or g["weight_decay"] or g["maximize"]
                                             or g.get("capturable") or g.get("differentiable")
                                             or g.get("decoupled_weight_decay")
                                             or isinstance(g["lr"], torch.Tensor))

    def __call__(self) -> None:
        optim = self.optim
        params = optim.param_groups[0]["params"]
        first = optim.state.get(params[0]) if params else None
        if first is None or not self._plain():
            optim.step()
            return
        key = (id(first["exp_avg"]), id(first["step"]), id(params[0].grad), id(params[-1].grad))
        if key != self._key:
            states = [optim.state[p] for p in params]
            if any("exp_avg" not in st or p.grad is None for st, p in zip(states, params, strict=True)):
                optim.step()
                return
            self._lists = ([p.detach() for p in params], [p.grad for p in params],
                           [st["exp_avg"] for st in states], [st["exp_avg_sq"] for st in states],
                           [st["step"] for st in states])
            self._key = key
        g = optim.param_groups[0]
        ps, grads, m, v, steps = self._lists
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(ps, grads, m, v, [], steps, lr=g["lr"], beta1=g["betas"][0], beta2=g["betas"][1],
                           weight_decay=0.0, eps=g["eps"], amsgrad=False, maximize=False)


# ---- hand-written forward/backward of ReLU MLPs ------------------------------------------------------
# The fast paths below run the networks as explicit matmuls and write the gradients straight into
# preallocated `.grad` buffers, in the layouts the BLAS is fastest at. Profiling the autograd version at the
# paper's sizes showed the weight gradients of the 750x750 layers coming out transposed and costing up to 2x
# a plain matmul (plus a strided copy under bf16 autocast), and a long tail of small autograd kernels.
# Each layer is a (weight, bias) pair: 2-D (out, in) / (out,) for one network, or 3-D (E, out, in) /
# (E, out) for an ensemble of E networks run as one batched matmul on inputs (E, B, in).
# A 2-D layer applied to a 3-D input is a network shared by the whole ensemble (one (E*B)-row matmul).
Layer = tuple[torch.Tensor, torch.Tensor]
_aten = torch.ops.aten


def _linear(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    if w.dim() == 3:
        return torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
    if x.dim() == 3:
        return torch.addmm(b, x.reshape(-1, x.shape[-1]), w.t()).view(*x.shape[:-1], w.shape[0])
    return torch.addmm(b, x, w.t())


def _mlp_out(x: torch.Tensor, layers: Sequence[Layer]) -> torch.Tensor:
    """Output (before any squashing) of a ReLU MLP; differentiable (used by the autograd paths)."""
    for i, (w, b) in enumerate(layers):
        x = _linear(x, w, b)
        if i < len(layers) - 1:
            x = F.relu(x)
    return x


def _mlp_forward(x: torch.Tensor, layers: Sequence[Layer], relu_last: bool = False) -> list[torch.Tensor]:
    """[input, hidden activations..., output]; the input is cast to the layers' dtype (bf16 mode)."""
    x = x.to(layers[0][0].dtype)
    acts = [x]
    for i, (w, b) in enumerate(layers):
        x = _linear(x, w, b)
        if relu_last or i < len(layers) - 1:
            x = torch.relu(x)
        acts.append(x)
    return acts


def _weight_grad(g: torch.Tensor, x: torch.Tensor, out: torch.Tensor) -> None:
    """out <- g^T x (summed over the batch), computed directly in out's (out, in) layout."""
    if g.dim() == 3 and out.dim() == 3:
        res = torch.bmm(g.transpose(1, 2), x, out=out) if out.dtype == g.dtype else torch.bmm(g.transpose(1, 2), x)
    else:  # a network shared by an ensemble: its gradient sums over all rows
        g2, x2 = g.reshape(-1, g.shape[-1]), x.reshape(-1, x.shape[-1])
        res = torch.mm(g2.t(), x2, out=out) if out.dtype == g.dtype else torch.mm(g2.t(), x2)
    if res is not out:
        out.copy_(res)


def _bias_grad(g: torch.Tensor, out: torch.Tensor) -> None:
    dims = (1,) if out.dim() == 2 else tuple(range(g.dim() - 1))
    torch.sum(g, dims, dtype=out.dtype, out=out)


def _input_grad(g: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    if w.dim() == 3:
        return torch.bmm(g, w)
    if g.dim() == 3:
        return torch.mm(g.reshape(-1, g.shape[-1]), w).view(*g.shape[:-1], w.shape[1])
    return torch.mm(g, w)


def _mlp_backward(acts: Sequence[torch.Tensor], layers: Sequence[Layer], grad_out: torch.Tensor,
                  grads: Sequence[Layer] | None, need_input_grad: bool, relu_last: bool = False):
    """Backward of `_mlp_forward`: writes weight/bias gradients into `grads` (None: the network is frozen,
    only the input gradient is wanted) and returns the input gradient (float32) or None."""
    g = grad_out.to(layers[0][0].dtype)
    if relu_last:
        g = _aten.threshold_backward(g, acts[-1], 0.0)
    for i in range(len(layers) - 1, -1, -1):
        if grads is not None:
            _weight_grad(g, acts[i], grads[i][0])
            _bias_grad(g, grads[i][1])
        if i == 0 and not need_input_grad:
            return None
        g = _input_grad(g, layers[i][0])
        if i > 0:
            g = _aten.threshold_backward(g, acts[i], 0.0)  # acts[i] = relu(...) > 0 exactly where x > 0
    return g.float()


def linear_layers(module: nn.Module) -> list[Layer]:
    return [(m.weight, m.bias) for m in module.modules() if isinstance(m, nn.Linear)]


PRECISIONS = ("fp32", "bf16")


class _Shadow:
    """The tensors the fast path multiplies with: the parameters themselves in fp32; in bf16 mode, bf16
    copies refreshed after every optimiser step (the optimiser keeps fp32 master weights and states)."""

    def __init__(self, tensors: Sequence[torch.Tensor], precision: str):
        if precision not in PRECISIONS:
            raise ValueError(f"setting 'precision' (cvae.precision / policy.precision) must be one of "
                             f"{', '.join(PRECISIONS)}, got {precision!r}")
        self.src = [t.detach() for t in tensors]
        self.bf16 = precision == "bf16"
        self.tensors = [t.to(torch.bfloat16) for t in self.src] if self.bf16 else self.src

    def refresh(self) -> None:
        if self.bf16:
            torch._foreach_copy_(self.tensors, self.src)


def _grad_buffers(params: Sequence[torch.Tensor]) -> list[torch.Tensor]:
    return [torch.zeros_like(p) for p in params]


def _attach(params: Sequence[torch.Tensor], grads: Sequence[torch.Tensor]) -> None:
    # The autograd path or a user's zero_grad(set_to_none=True) may have dropped them.
    if params[0].grad is not grads[0]:
        for p, g in zip(params, grads, strict=True):
            p.grad = g


def _pairs(flat: Sequence[torch.Tensor]) -> list[Layer]:
    return [(flat[i], flat[i + 1]) for i in range(0, len(flat), 2)]


def _flat(layers: Sequence[Layer]) -> list[torch.Tensor]:
    return [t for layer in layers for t in layer]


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
        q = _mlp_out(sa.expand(2, *sa.shape), self.layers())
        return q[0], q[1]

    def _head(self, sa: torch.Tensor, i: int) -> torch.Tensor:
        return _mlp_out(sa, [(w[i], b[i]) for w, b in self.layers()])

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
    """Phase 1: fit the CVAE to (s, a) pairs of the dataset.

    `update` runs a hand-written forward/backward (`fast=True`, default) that computes exactly the loss and
    gradients of `update_autograd` (tests compare them); `precision="bf16"` (opt-in) runs the matmuls in
    bfloat16 (AMX on recent Xeons) with float32 master weights, optimiser states, losses and squashing.
    """

    def __init__(self, cvae: CVAE, lr: float, kl_weight: float, *, precision: str = "fp32", fast: bool = True):
        self.cvae = cvae
        self.kl_weight = float(kl_weight)
        self.params = list(cvae.parameters())
        self.optim = make_adam(self.params, lr)
        self._adam_step = AdamStep(self.optim)
        self.fast, self.precision = bool(fast), precision
        layers = linear_layers(cvae.encoder) + [(cvae.mean.weight, cvae.mean.bias),
                                                (cvae.log_std.weight, cvae.log_std.bias)] + linear_layers(cvae.decoder)
        flat = _flat(layers)
        if [id(t) for t in flat] != [id(p) for p in self.params]:
            raise TypeError("CVAETrainer's fast path needs the CVAE built by plas.algorithm.CVAE")
        self._shadow = _Shadow(flat, precision)
        self._grads = _grad_buffers(flat)
        self._n_enc = len(linear_layers(cvae.encoder))

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        if not self.fast:
            return self.update_autograd(batch)
        with torch.no_grad():
            loss, recon_loss, kl = self._fast_step(batch.state, batch.action)
        return {"train/cvae_loss": loss, "train/recon_loss": recon_loss, "train/kl": kl}

    def _fast_step(self, s: torch.Tensor, a: torch.Tensor):
        cvae, ne = self.cvae, self._n_enc
        layers, grads = _pairs(self._shadow.tensors), _pairs(self._grads)
        enc, (wm, bm), (wl, bl), dec = layers[:ne], layers[ne], layers[ne + 1], layers[ne + 2:]
        g_enc, g_mean, g_log_std, g_dec = grads[:ne], grads[ne], grads[ne + 1], grads[ne + 2:]
        noise = torch.randn(s.shape[0], cvae.latent_dim, device=s.device)  # the draw randn_like(std) makes
        enc_acts = _mlp_forward(torch.cat([s, a], dim=1), enc, relu_last=True)
        h = enc_acts[-1]
        w_heads = torch.cat([wm, wl])  # both heads as one matmul (tiny inner sizes are slow in BLAS)
        mean, raw = _linear(h, w_heads, torch.cat([bm, bl])).float().split(cvae.latent_dim, dim=1)
        log_std = raw.clamp(CVAE.LOG_STD_MIN, CVAE.LOG_STD_MAX)
        std = log_std.exp()
        z = mean + std * noise
        dec_acts = _mlp_forward(torch.cat([s, z], dim=1), dec)
        t = torch.tanh(dec_acts[-1].float())
        diff = cvae.max_action * t - a
        recon_loss = (diff * diff).mean()
        kl = (-0.5 * (1 + 2 * log_std - mean * mean - std * std)).mean()  # log(std^2) = 2 log_std
        loss = recon_loss + self.kl_weight * kl

        d_pre = _aten.tanh_backward(diff * (2.0 * cvae.max_action / diff.numel()), t)
        dz = _mlp_backward(dec_acts, dec, d_pre, g_dec, need_input_grad=True)[:, s.shape[1]:]
        c = self.kl_weight / mean.numel()
        d_mean = dz + c * mean
        in_range = (raw >= CVAE.LOG_STD_MIN) & (raw <= CVAE.LOG_STD_MAX)  # clamp passes gradient inside
        d_raw = torch.where(in_range, dz * noise * std + c * (std * std - 1.0), 0.0)
        d_mean, d_raw = d_mean.to(h.dtype), d_raw.to(h.dtype)
        for g, (gw, gb) in ((d_mean, g_mean), (d_raw, g_log_std)):
            _weight_grad(g, h, gw)
            _bias_grad(g, gb)
        dh = _input_grad(torch.cat([d_mean, d_raw], dim=1), w_heads)
        _mlp_backward(enc_acts, enc, dh, g_enc, need_input_grad=False, relu_last=True)
        _attach(self.params, self._grads)
        self._adam_step()
        self._shadow.refresh()
        return loss, recon_loss, kl

    def update_autograd(self, batch: Batch) -> dict[str, torch.Tensor]:
        """The plain autograd update (reference for the fast path; bf16 through torch.autocast)."""
        with torch.autocast(batch.state.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"):
            recon, mean, std = self.cvae(batch.state, batch.action)
        loss, recon_loss, kl = cvae_loss(recon.float(), batch.action, mean.float(), std.float(), self.kl_weight)
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        self._shadow.refresh()
        return {"train/cvae_loss": loss.detach(), "train/recon_loss": recon_loss.detach(),
                "train/kl": kl.detach()}

    def state_dict(self) -> dict:
        return {"cvae": self.cvae.state_dict(), "optim": self.optim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.cvae.load_state_dict(state["cvae"])
        self.optim.load_state_dict(state["optim"])
        self._shadow.refresh()


def _ensemble(layers: Sequence[Layer]) -> list[Layer]:
    """(out, in) layers of one network as an ensemble of one: (1, out, in) views of the same storage."""
    return [(w.unsqueeze(0), b.unsqueeze(0)) for w, b in layers]


class PolicyKernel:
    """One policy-phase step (critic update, actor update, Polyak averaging) for K independent members at
    once, every tensor carrying a leading member dimension: actor / perturbation layers (K, out, in), the
    twin critics (2K, out, in) (member k's Q1, Q2 at 2k, 2k + 1), the frozen decoder either shared (2-D,
    one (K*B)-row matmul) or one per member (3-D). Batches are (K, B, dim). `max_latent_action` and
    `epsilon` may differ per member (floats or (K, 1, 1) tensors). Members never mix: each one's
    gradients are those of its own loss, as in a separate run.
    """

    def __init__(self, *, actor, actor_grads, perturbation, perturbation_grads, critic, critic_grads,
                 actor_target, perturbation_target, critic_target_, decoder, max_action: float,
                 max_latent_action, epsilon, discount: float, lmbda: float, tau: float,
                 actor_optim, critic_optim, actor_params, actor_param_grads, critic_params, critic_param_grads,
                 precision: str = "fp32"):
        self.actor_g, self.pert_g, self.critic_g = actor_grads, perturbation_grads, critic_grads
        self.has_pert = perturbation is not None
        self.sh_actor = _Shadow(_flat(actor) + (_flat(perturbation) if self.has_pert else []), precision)
        self.sh_critic = _Shadow(_flat(critic), precision)
        self.targets = _flat(actor_target) + (_flat(perturbation_target) if self.has_pert else []) + \
            _flat(critic_target_)
        self.sources = _flat(actor) + (_flat(perturbation) if self.has_pert else []) + _flat(critic)
        self.sh_target = _Shadow(self.targets, precision)
        self.sh_decoder = _Shadow(_flat(decoder), precision)
        self.n_actor, self.n_pert = len(actor), len(perturbation) if self.has_pert else 0
        self.max_action, self.mla, self.eps = float(max_action), max_latent_action, epsilon
        self.discount, self.lmbda, self.tau = float(discount), float(lmbda), float(tau)
        self.actor_optim, self.critic_optim = actor_optim, critic_optim
        self.actor_step, self.critic_step = AdamStep(actor_optim), AdamStep(critic_optim)
        # the optimisers' parameters and the gradient tensors to attach to them (same order and shapes)
        self.actor_params, self.actor_grad_buffers = list(actor_params), list(actor_param_grads)
        self.critic_params, self.critic_grad_buffers = list(critic_params), list(critic_param_grads)

    def refresh(self) -> None:
        """After parameters were changed from outside (load_state_dict): refresh the bf16 copies."""
        for sh in (self.sh_actor, self.sh_critic, self.sh_target):
            sh.refresh()

    def _split_actor(self, shadow: _Shadow):
        layers = _pairs(shadow.tensors)
        return layers[:self.n_actor], layers[self.n_actor:self.n_actor + self.n_pert]

    @staticmethod
    def _twin_input(x: torch.Tensor) -> torch.Tensor:
        k, b, d = x.shape
        return x.unsqueeze(1).expand(k, 2, b, d).reshape(2 * k, b, d)

    def step(self, s, a, r, ns, nd) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(critic_loss, actor_loss, q1_mean), each of shape (K,)."""
        k, b, sdim = s.shape
        ma = self.max_action
        dec = _pairs(self.sh_decoder.tensors)
        # ---- critic target: y = r + not_done * discount * (lmbda min + (1 - lmbda) max)(Q'(s', pi'(s')))
        t_layers = _pairs(self.sh_target.tensors)
        t_actor, t_pert = t_layers[:self.n_actor], t_layers[self.n_actor:self.n_actor + self.n_pert]
        t_critic = t_layers[self.n_actor + self.n_pert:]
        zt = self.mla * torch.tanh(_mlp_forward(ns, t_actor)[-1].float())
        # The actor's forward pass does not depend on the critic update, so it runs here, and the frozen
        # decoder decodes the target's and the actor's latents in one pass of 2B rows per member (one
        # product per layer instead of two: the decoder's 750x750 layer is a third of the step's arithmetic).
        actor, pert = self._split_actor(self.sh_actor)
        u_acts = _mlp_forward(s, actor)
        tu = torch.tanh(u_acts[-1].float())
        both = torch.cat([torch.cat([ns, zt], -1), torch.cat([s, self.mla * tu], -1)], dim=1)
        dec_acts = _mlp_forward(both, dec)
        t_dec = torch.tanh(dec_acts[-1].float())
        at, tv = ma * t_dec[:, :b], t_dec[:, b:]
        d_acts = [x[:, b:] for x in dec_acts]  # the actor's half, for the backward through the decoder
        if self.has_pert:
            xi = self.eps * torch.tanh(_mlp_forward(torch.cat([ns, at], -1), t_pert)[-1].float())
            at = (at + xi).clamp(-ma, ma)
        tq = _mlp_forward(self._twin_input(torch.cat([ns, at], -1)), t_critic)[-1].float().view(k, 2, b, 1)
        y = critic_target(r, nd, tq[:, 0], tq[:, 1], self.discount, self.lmbda)
        # ---- critic: sum of the two MSEs, gradients straight into the critic's buffers
        critic = _pairs(self.sh_critic.tensors)
        c_acts = _mlp_forward(self._twin_input(torch.cat([s, a], -1)), critic)
        q = c_acts[-1].float().view(k, 2, b, 1)
        diff = q - y.unsqueeze(1)
        critic_loss = (diff * diff).mean(dim=(2, 3)).sum(dim=1)
        _mlp_backward(c_acts, critic, (diff * (2.0 / b)).view(2 * k, b, 1), self.critic_g, need_input_grad=False)
        _attach(self.critic_params, self.critic_grad_buffers)
        self.critic_step()
        self.sh_critic.refresh()
        # ---- actor: -Q1(s, pi(s)) with the updated critic, through the frozen decoder
        act = ma * tv
        if self.has_pert:
            p_acts = _mlp_forward(torch.cat([s, act], -1), pert)
            tw = torch.tanh(p_acts[-1].float())
            pre = act + self.eps * tw
            act = pre.clamp(-ma, ma)
        q1_layers = [(w.view(k, 2, *w.shape[1:])[:, 0], bb.view(k, 2, -1)[:, 0]) for w, bb in critic]
        q_acts = _mlp_forward(torch.cat([s, act], -1), q1_layers)
        actor_loss = -q_acts[-1].float().mean(dim=(1, 2))
        d_q = torch.full((k, b, 1), -1.0 / b, device=s.device)
        d_act = _mlp_backward(q_acts, q1_layers, d_q, None, need_input_grad=True)[..., sdim:]
        if self.has_pert:
            d_pre = torch.where((pre >= -ma) & (pre <= ma), d_act, 0.0)
            d_w = _aten.tanh_backward(d_pre * self.eps, tw)
            d_act = d_pre + _mlp_backward(p_acts, pert, d_w, self.pert_g, need_input_grad=True)[..., sdim:]
        d_v = _aten.tanh_backward(d_act * ma, tv)
        d_z = _mlp_backward(d_acts, dec, d_v, None, need_input_grad=True)[..., sdim:]
        d_u = _aten.tanh_backward(d_z * self.mla, tu)
        _mlp_backward(u_acts, actor, d_u, self.actor_g, need_input_grad=False)
        _attach(self.actor_params, self.actor_grad_buffers)
        self.actor_step()
        self.sh_actor.refresh()
        # ---- targets
        torch._foreach_lerp_(self.targets, self.sources, self.tau)
        self.sh_target.refresh()
        return critic_loss, actor_loss, q[:, 0].mean(dim=(1, 2))


class PolicyTrainer:
    """Phase 2: latent policy (+ perturbation) and twin critics on top of a frozen CVAE.

    `update` is the hand-written fast path (`PolicyKernel` with one member); `update_autograd` is the plain
    autograd version it is tested against. `precision="bf16"` is the opt-in bf16-matmul mode.
    """

    def __init__(self, cvae: CVAE, state_dim: int, action_dim: int, *, hidden: Sequence[int],
                 perturbation_hidden: Sequence[int], max_latent_action: float, epsilon: float,
                 actor_lr: float, critic_lr: float, discount: float, tau: float, lmbda: float,
                 precision: str = "fp32", fast: bool = True):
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
        self.fast, self.precision = bool(fast), precision
        self.kernel = self._make_kernel()

    def _make_kernel(self) -> PolicyKernel:
        pol, tgt = self.policy, self.policy_target
        actor, t_actor = linear_layers(pol.actor), linear_layers(tgt.actor)
        pert = linear_layers(pol.perturbation) if pol.perturbation is not None else None
        t_pert = linear_layers(tgt.perturbation) if pol.perturbation is not None else None
        a_grads = _grad_buffers(_flat(actor) + (_flat(pert) if pert else []))
        critic_flat = _flat(self.critic.layers())  # layer order, not the module's (weights..., biases...)
        c_grads = _grad_buffers(critic_flat)
        a_grad_layers = _pairs(a_grads)
        return PolicyKernel(
            actor=_ensemble(actor), actor_grads=_ensemble(a_grad_layers[:len(actor)]),
            perturbation=_ensemble(pert) if pert else None,
            perturbation_grads=_ensemble(a_grad_layers[len(actor):]) if pert else None,
            critic=self.critic.layers(), critic_grads=_pairs(c_grads),
            actor_target=_ensemble(t_actor), perturbation_target=_ensemble(t_pert) if pert else None,
            critic_target_=self.critic_target.layers(), decoder=linear_layers(self.cvae.decoder),
            max_action=self.cvae.max_action, max_latent_action=pol.actor.max_latent_action,
            epsilon=pol.perturbation.epsilon if pert else 0.0, discount=self.discount, lmbda=self.lmbda,
            tau=self.tau, actor_optim=self.actor_optim, critic_optim=self.critic_optim,
            actor_params=self.actor_params, actor_param_grads=a_grads, critic_params=critic_flat,
            critic_param_grads=c_grads, precision=self.precision)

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
        if not self.fast:
            return self.update_autograd(batch)
        with torch.no_grad():
            c, a, q = self.kernel.step(*(x.unsqueeze(0) for x in batch))
        return {"train/critic_loss": c[0], "train/actor_loss": a[0], "train/q1_mean": q[0]}

    def update_autograd(self, batch: Batch) -> dict[str, torch.Tensor]:
        """The plain autograd update (reference for the fast path; bf16 through torch.autocast)."""
        with torch.autocast(batch.state.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"):
            critic_loss, q1 = self.critic_loss(batch)
        self.critic_optim.zero_grad(set_to_none=True)
        critic_loss.float().backward()
        self.critic_optim.step()

        with torch.autocast(batch.state.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"):
            actor_loss = self.actor_loss(batch)
        self.actor_optim.zero_grad(set_to_none=True)
        # Gradients flow through the critic and the frozen decoder, but only the actor's leaves get them.
        actor_loss.float().backward(inputs=self.actor_params)
        self.actor_optim.step()

        polyak_update(self.critic_target, self.critic, self.tau)
        polyak_update(self.policy_target, self.policy, self.tau)
        self.kernel.refresh()
        return {"train/critic_loss": critic_loss.detach().float(), "train/actor_loss": actor_loss.detach().float(),
                "train/q1_mean": q1.detach().float().mean()}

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
        self.kernel.refresh()
