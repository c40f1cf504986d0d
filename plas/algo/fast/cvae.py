"""The CVAE phase's update, forward and backward written by hand (`cvae.impl=fast`, the default).

Computes exactly the loss and gradients of `plas.algo.plas.CVAETrainer.update` (tests compare them on fixed
inputs), then the same fused Adam step; `precision: bf16` runs the matmuls in bfloat16 on working copies of
the float32 weights, `precision: tf32` the float32 matmuls in TensorFloat-32 on CUDA.
"""

from __future__ import annotations

import torch

from plas.algo.fast.kernels import (
    AdamStep,
    WorkingCopy,
    _aten,
    attach_grads,
    bias_grad,
    flatten_layers,
    grad_buffers,
    input_grad,
    linear,
    linear_layers,
    mlp_backward,
    mlp_forward,
    pairs,
    weight_grad,
)
from plas.algo.networks import CVAE
from plas.algo.plas import CVAETrainer
from plas.algo.precision import matmul_mode
from plas.data.batch import Batch


class FastCVAETrainer(CVAETrainer):
    """`CVAETrainer` with the hand-written step; `reference_update` runs the readable one on this state."""

    def __init__(self, cvae: CVAE, settings):
        super().__init__(cvae, settings)
        self._adam_step = AdamStep(self.optim)
        heads = [(cvae.mean.weight, cvae.mean.bias), (cvae.log_std.weight, cvae.log_std.bias)]
        layers = linear_layers(cvae.encoder) + heads + linear_layers(cvae.decoder)
        flat = flatten_layers(layers)
        if [id(t) for t in flat] != [id(p) for p in self.params]:
            raise TypeError("FastCVAETrainer needs the CVAE built by plas.algo.networks.CVAE")
        self._working = WorkingCopy(flat, self.precision)
        self._grads = grad_buffers(flat)
        self._n_enc = len(linear_layers(cvae.encoder))

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        with torch.no_grad(), matmul_mode(self.precision):
            loss, recon_loss, kl = self._fast_step(batch.state, batch.action)
        return {"train/cvae_loss": loss, "train/recon_loss": recon_loss, "train/kl": kl}

    def reference_update(self, batch: Batch) -> dict[str, torch.Tensor]:
        out = super().update(batch)
        self._working.refresh()
        return out

    def _fast_step(self, s: torch.Tensor, a: torch.Tensor):
        cvae, ne = self.cvae, self._n_enc
        layers, grads = pairs(self._working.tensors), pairs(self._grads)
        enc, (wm, bm), (wl, bl), dec = layers[:ne], layers[ne], layers[ne + 1], layers[ne + 2:]
        g_enc, g_mean, g_log_std, g_dec = grads[:ne], grads[ne], grads[ne + 1], grads[ne + 2:]
        noise = torch.randn(s.shape[0], cvae.latent_dim, device=s.device)  # the draw randn_like(std) makes
        enc_acts = mlp_forward(torch.cat([s, a], dim=1), enc, relu_last=True)
        h = enc_acts[-1]
        w_heads = torch.cat([wm, wl])  # both heads as one matmul (tiny inner sizes are slow in BLAS)
        mean, raw = linear(h, w_heads, torch.cat([bm, bl])).float().split(cvae.latent_dim, dim=1)
        log_std = raw.clamp(CVAE.LOG_STD_MIN, CVAE.LOG_STD_MAX)
        std = log_std.exp()
        z = mean + std * noise
        dec_acts = mlp_forward(torch.cat([s, z], dim=1), dec)
        t = torch.tanh(dec_acts[-1].float())
        diff = cvae.max_action * t - a
        recon_loss = (diff * diff).mean()
        kl = (-0.5 * (1 + 2 * log_std - mean * mean - std * std)).mean()  # log(std^2) = 2 log_std
        loss = recon_loss + self.kl_weight * kl

        d_pre = _aten.tanh_backward(diff * (2.0 * cvae.max_action / diff.numel()), t)
        dz = mlp_backward(dec_acts, dec, d_pre, g_dec, need_input_grad=True)[:, s.shape[1]:]
        c = self.kl_weight / mean.numel()
        d_mean = dz + c * mean
        in_range = (raw >= CVAE.LOG_STD_MIN) & (raw <= CVAE.LOG_STD_MAX)  # clamp passes gradient inside
        d_raw = torch.where(in_range, dz * noise * std + c * (std * std - 1.0), 0.0)
        d_mean, d_raw = d_mean.to(h.dtype), d_raw.to(h.dtype)
        for g, (gw, gb) in ((d_mean, g_mean), (d_raw, g_log_std)):
            weight_grad(g, h, gw)
            bias_grad(g, gb)
        dh = input_grad(torch.cat([d_mean, d_raw], dim=1), w_heads)
        mlp_backward(enc_acts, enc, dh, g_enc, need_input_grad=False, relu_last=True)
        attach_grads(self.params, self._grads)
        self._adam_step()
        self._working.refresh()
        return loss, recon_loss, kl

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self._working.refresh()
