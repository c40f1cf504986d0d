"""The policy phase's update, forward and backward written by hand (`policy.impl=fast`, the default).

`PolicyStepKernel` is one step (critic update, actor update, Polyak averaging) for K members at once; a single
run is K = 1 (`FastPolicyTrainer`), `plas.algo.fast.batched` stacks several runs. Tests check it against the
readable `plas.algo.plas.PolicyTrainer.update` on fixed inputs.
"""

from __future__ import annotations

import torch

from plas.algo.fast.kernels import (
    AdamStep,
    WorkingCopy,
    _aten,
    as_ensemble,
    attach_grads,
    flatten_layers,
    grad_buffers,
    mlp_backward,
    mlp_forward,
    pairs,
)
from plas.algo.networks import CVAE, linear_layers
from plas.algo.plas import PolicyTrainer, critic_target, matmul_mode
from plas.data.batch import Batch


class PolicyStepKernel:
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
        self.sh_actor = WorkingCopy(flatten_layers(actor) + (flatten_layers(perturbation) if self.has_pert else []), precision)
        self.sh_critic = WorkingCopy(flatten_layers(critic), precision)
        self.targets = flatten_layers(actor_target) + (flatten_layers(perturbation_target) if self.has_pert else []) + \
            flatten_layers(critic_target_)
        self.sources = flatten_layers(actor) + (flatten_layers(perturbation) if self.has_pert else []) + flatten_layers(critic)
        self.sh_target = WorkingCopy(self.targets, precision)
        self.sh_decoder = WorkingCopy(flatten_layers(decoder), precision)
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

    def _split_actor(self, shadow: WorkingCopy):
        layers = pairs(shadow.tensors)
        return layers[:self.n_actor], layers[self.n_actor:self.n_actor + self.n_pert]

    @staticmethod
    def _twin_input(x: torch.Tensor) -> torch.Tensor:
        k, b, d = x.shape
        return x.unsqueeze(1).expand(k, 2, b, d).reshape(2 * k, b, d)

    def step(self, s, a, r, ns, nd) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(critic_loss, actor_loss, q1_mean), each of shape (K,)."""
        k, b, sdim = s.shape
        ma = self.max_action
        dec = pairs(self.sh_decoder.tensors)
        # ---- critic target: y = r + not_done * discount * (lmbda min + (1 - lmbda) max)(Q'(s', pi'(s')))
        t_layers = pairs(self.sh_target.tensors)
        t_actor, t_pert = t_layers[:self.n_actor], t_layers[self.n_actor:self.n_actor + self.n_pert]
        t_critic = t_layers[self.n_actor + self.n_pert:]
        zt = self.mla * torch.tanh(mlp_forward(ns, t_actor)[-1].float())
        # The actor's forward pass does not depend on the critic update, so it runs here, and the frozen
        # decoder decodes the target's and the actor's latents in one pass of 2B rows per member (one
        # product per layer instead of two: the decoder's 750x750 layer is a third of the step's arithmetic).
        actor, pert = self._split_actor(self.sh_actor)
        u_acts = mlp_forward(s, actor)
        tu = torch.tanh(u_acts[-1].float())
        both = torch.cat([torch.cat([ns, zt], -1), torch.cat([s, self.mla * tu], -1)], dim=1)
        dec_acts = mlp_forward(both, dec)
        t_dec = torch.tanh(dec_acts[-1].float())
        at, tv = ma * t_dec[:, :b], t_dec[:, b:]
        d_acts = [x[:, b:] for x in dec_acts]  # the actor's half, for the backward through the decoder
        if self.has_pert:
            xi = self.eps * torch.tanh(mlp_forward(torch.cat([ns, at], -1), t_pert)[-1].float())
            at = (at + xi).clamp(-ma, ma)
        tq = mlp_forward(self._twin_input(torch.cat([ns, at], -1)), t_critic)[-1].float().view(k, 2, b, 1)
        y = critic_target(r, nd, tq[:, 0], tq[:, 1], self.discount, self.lmbda)
        # ---- critic: sum of the two MSEs, gradients straight into the critic's buffers
        critic = pairs(self.sh_critic.tensors)
        c_acts = mlp_forward(self._twin_input(torch.cat([s, a], -1)), critic)
        q = c_acts[-1].float().view(k, 2, b, 1)
        diff = q - y.unsqueeze(1)
        critic_loss = (diff * diff).mean(dim=(2, 3)).sum(dim=1)
        mlp_backward(c_acts, critic, (diff * (2.0 / b)).view(2 * k, b, 1), self.critic_g, need_input_grad=False)
        attach_grads(self.critic_params, self.critic_grad_buffers)
        self.critic_step()
        self.sh_critic.refresh()
        # ---- actor: -Q1(s, pi(s)) with the updated critic, through the frozen decoder
        act = ma * tv
        if self.has_pert:
            p_acts = mlp_forward(torch.cat([s, act], -1), pert)
            tw = torch.tanh(p_acts[-1].float())
            pre = act + self.eps * tw
            act = pre.clamp(-ma, ma)
        q1_layers = [(w.view(k, 2, *w.shape[1:])[:, 0], bb.view(k, 2, -1)[:, 0]) for w, bb in critic]
        q_acts = mlp_forward(torch.cat([s, act], -1), q1_layers)
        actor_loss = -q_acts[-1].float().mean(dim=(1, 2))
        d_q = torch.full((k, b, 1), -1.0 / b, device=s.device)
        d_act = mlp_backward(q_acts, q1_layers, d_q, None, need_input_grad=True)[..., sdim:]
        if self.has_pert:
            d_pre = torch.where((pre >= -ma) & (pre <= ma), d_act, 0.0)
            d_w = _aten.tanh_backward(d_pre * self.eps, tw)
            d_act = d_pre + mlp_backward(p_acts, pert, d_w, self.pert_g, need_input_grad=True)[..., sdim:]
        d_v = _aten.tanh_backward(d_act * ma, tv)
        d_z = mlp_backward(d_acts, dec, d_v, None, need_input_grad=True)[..., sdim:]
        d_u = _aten.tanh_backward(d_z * self.mla, tu)
        mlp_backward(u_acts, actor, d_u, self.actor_g, need_input_grad=False)
        attach_grads(self.actor_params, self.actor_grad_buffers)
        self.actor_step()
        self.sh_actor.refresh()
        # ---- targets
        torch._foreach_lerp_(self.targets, self.sources, self.tau)
        self.sh_target.refresh()
        return critic_loss, actor_loss, q[:, 0].mean(dim=(1, 2))


class FastPolicyTrainer(PolicyTrainer):
    """`PolicyTrainer` with the hand-written step (a `PolicyStepKernel` of one member); `reference_update` runs
    the readable one on the same state."""

    def __init__(self, cvae: CVAE, state_dim: int, action_dim: int, policy, perturbation):
        super().__init__(cvae, state_dim, action_dim, policy, perturbation)
        self.kernel = self._make_kernel()

    def _make_kernel(self) -> PolicyStepKernel:
        pol, tgt = self.policy, self.policy_target
        actor, t_actor = linear_layers(pol.actor), linear_layers(tgt.actor)
        pert = linear_layers(pol.perturbation) if pol.perturbation is not None else None
        t_pert = linear_layers(tgt.perturbation) if pol.perturbation is not None else None
        a_grads = grad_buffers(flatten_layers(actor) + (flatten_layers(pert) if pert else []))
        critic_flat = flatten_layers(self.critic.layers())  # layer order, not the module's (weights..., biases...)
        c_grads = grad_buffers(critic_flat)
        a_grad_layers = pairs(a_grads)
        return PolicyStepKernel(
            actor=as_ensemble(actor), actor_grads=as_ensemble(a_grad_layers[:len(actor)]),
            perturbation=as_ensemble(pert) if pert else None,
            perturbation_grads=as_ensemble(a_grad_layers[len(actor):]) if pert else None,
            critic=self.critic.layers(), critic_grads=pairs(c_grads),
            actor_target=as_ensemble(t_actor), perturbation_target=as_ensemble(t_pert) if pert else None,
            critic_target_=self.critic_target.layers(), decoder=linear_layers(self.cvae.decoder),
            max_action=self.cvae.max_action, max_latent_action=pol.actor.max_latent_action,
            epsilon=pol.perturbation.epsilon if pert else 0.0, discount=self.discount, lmbda=self.lmbda,
            tau=self.tau, actor_optim=self.actor_optim, critic_optim=self.critic_optim,
            actor_params=self.actor_params, actor_param_grads=a_grads, critic_params=critic_flat,
            critic_param_grads=c_grads, precision=self.precision)

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        with torch.no_grad(), matmul_mode(self.precision):
            c, a, q = self.kernel.step(*(x.unsqueeze(0) for x in batch))
        return {"train/critic_loss": c[0], "train/actor_loss": a[0], "train/q1_mean": q[0]}

    def reference_update(self, batch: Batch) -> dict[str, torch.Tensor]:
        out = super().update(batch)
        self.kernel.refresh()
        return out

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.kernel.refresh()
