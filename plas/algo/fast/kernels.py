"""Hand-written forward/backward of ReLU MLPs, the fused Adam step, and bf16 working copies: the pieces the
fast trainers (`plas.algo.fast.cvae`, `plas.algo.fast.policy`) are built from.

Why by hand: profiling the autograd update at the paper's sizes showed the weight gradients of the 750x750
layers coming out transposed and costing up to 2x a plain matmul (plus a strided copy under bf16 autocast),
and a long tail of small autograd kernels. Here the networks run as explicit matmuls and the gradients are
written straight into preallocated `.grad` buffers, in the layouts the BLAS is fastest at.

Each layer is a (weight, bias) pair: 2-D (out, in) / (out,) for one network, or 3-D (E, out, in) / (E, out)
for an ensemble of E networks run as one batched matmul on inputs (E, B, in). A 2-D layer applied to a 3-D
input is a network shared by the whole ensemble (one (E*B)-row matmul).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from plas.algo.precision import PRECISIONS

_aten = torch.ops.aten
Layer = tuple[torch.Tensor, torch.Tensor]  # (weight, bias) of one linear layer


def linear(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """x w^T + b for one network (2-D w) or an ensemble (3-D w, one batched matmul); a 2-D w applied to a 3-D
    x is one network shared by the ensemble (one matmul of all its rows)."""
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


def linear_layers(module: nn.Module) -> list[Layer]:
    """The (weight, bias) of every nn.Linear of a module, in order."""
    return [(m.weight, m.bias) for m in module.modules() if isinstance(m, nn.Linear)]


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


def mlp_forward(x: torch.Tensor, layers: Sequence[Layer], relu_last: bool = False) -> list[torch.Tensor]:
    """[input, hidden activations..., output]; the input is cast to the layers' dtype (bf16 mode)."""
    x = x.to(layers[0][0].dtype)
    acts = [x]
    for i, (w, b) in enumerate(layers):
        x = linear(x, w, b)
        if relu_last or i < len(layers) - 1:
            x = torch.relu(x)
        acts.append(x)
    return acts


def weight_grad(g: torch.Tensor, x: torch.Tensor, out: torch.Tensor) -> None:
    """out <- g^T x (summed over the batch), computed directly in out's (out, in) layout."""
    if g.dim() == 3 and out.dim() == 3:
        gt = g.transpose(1, 2)
        res = torch.bmm(gt, x, out=out) if out.dtype == g.dtype else torch.bmm(gt, x)
    else:  # a network shared by an ensemble: its gradient sums over all rows
        g2, x2 = g.reshape(-1, g.shape[-1]), x.reshape(-1, x.shape[-1])
        res = torch.mm(g2.t(), x2, out=out) if out.dtype == g.dtype else torch.mm(g2.t(), x2)
    if res is not out:
        out.copy_(res)


def bias_grad(g: torch.Tensor, out: torch.Tensor) -> None:
    dims = (1,) if out.dim() == 2 else tuple(range(g.dim() - 1))
    torch.sum(g, dims, dtype=out.dtype, out=out)


def input_grad(g: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    if w.dim() == 3:
        return torch.bmm(g, w)
    if g.dim() == 3:
        return torch.mm(g.reshape(-1, g.shape[-1]), w).view(*g.shape[:-1], w.shape[1])
    return torch.mm(g, w)


def mlp_backward(acts: Sequence[torch.Tensor], layers: Sequence[Layer], grad_out: torch.Tensor,
                  grads: Sequence[Layer] | None, need_input_grad: bool, relu_last: bool = False):
    """Backward of `mlp_forward`: writes weight/bias gradients into `grads` (None: the network is frozen,
    only the input gradient is wanted) and returns the input gradient (float32) or None."""
    g = grad_out.to(layers[0][0].dtype)
    if relu_last:
        g = _aten.threshold_backward(g, acts[-1], 0.0)
    for i in range(len(layers) - 1, -1, -1):
        if grads is not None:
            weight_grad(g, acts[i], grads[i][0])
            bias_grad(g, grads[i][1])
        if i == 0 and not need_input_grad:
            return None
        g = input_grad(g, layers[i][0])
        if i > 0:
            g = _aten.threshold_backward(g, acts[i], 0.0)  # acts[i] = relu(...) > 0 exactly where x > 0
    return g.float()


class WorkingCopy:
    """The tensors the fast path multiplies with: the parameters themselves in fp32 (and tf32); in bf16 mode,
    bf16 copies refreshed after every optimiser step (the optimiser keeps fp32 master weights and states)."""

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


def grad_buffers(params: Sequence[torch.Tensor]) -> list[torch.Tensor]:
    return [torch.zeros_like(p) for p in params]


def attach_grads(params: Sequence[torch.Tensor], grads: Sequence[torch.Tensor]) -> None:
    # The autograd path or a user's zero_grad(set_to_none=True) may have dropped them.
    if params[0].grad is not grads[0]:
        for p, g in zip(params, grads, strict=True):
            p.grad = g


def pairs(flat: Sequence[torch.Tensor]) -> list[Layer]:
    return [(flat[i], flat[i + 1]) for i in range(0, len(flat), 2)]


def flatten_layers(layers: Sequence[Layer]) -> list[torch.Tensor]:
    return [t for layer in layers for t in layer]


def with_member_dim(layers: Sequence[Layer]) -> list[Layer]:
    """Layers with a leading member dimension: (E, out, in) / (E, out) as they are, the (out, in) / (out,)
    layers of one network as an ensemble of one ((1, out, in) views of the same storage)."""
    return [(w if w.dim() == 3 else w.unsqueeze(0), b if b.dim() == 2 else b.unsqueeze(0)) for w, b in layers]
