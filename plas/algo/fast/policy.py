"""The policy phase's update, forward and backward written by hand (`policy.impl=fast`, the default).

`PolicyStepKernel` is one step (critic update, actor update, Polyak averaging) for K members at once, on the
tensors of one `PolicyStepTensors`; a single run is K = 1 (`FastPolicyTrainer`), `plas.algo.fast.batched`
stacks several runs. The twin critics are one `StackedCritic` (both heads' weights stacked, run as one batched
matmul). Tests check all of it against the readable `plas.algo.plas.PolicyTrainer.update` on fixed inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from plas.algo.fast.kernels import (
    AdamStep,
    Layer,
    WorkingCopy,
    _aten,
    attach_grads,
    flatten_layers,
    linear_layers,
    mlp_apply,
    mlp_backward,
    mlp_forward,
    pairs,
    with_member_dim,
)
from plas.algo.networks import CVAE, Critic
from plas.algo.plas import PolicyTrainer, critic_target, make_adam
from plas.algo.precision import matmul_mode
from plas.data.batch import Batch


class StackedCritic(nn.Module):
    """The two heads of a `Critic` held as one ensemble: every layer's weights stacked (2, out, in), so both
    heads run as one batched matmul (torch.baddbmm) instead of two chains of small kernels. Built from a
    `Critic` (same values); `forward` and `q1` are the `Critic`'s, so the readable update runs on it too.

    Checkpoints keep the `Critic`'s layout (`heads_state_dict` / `load_heads_state_dict`, and
    `heads_optimiser_state` / `stacked_optimiser_state` for the optimiser's), so a run may resume under either
    implementation.
    """

    def __init__(self, critic: Critic):
        super().__init__()
        heads = (critic.q1_net, critic.q2_net)
        linears = [[(name, m) for name, m in head.named_children() if isinstance(m, nn.Linear)]
                   for head in heads]
        q1, q2 = ([m for _, m in layers] for layers in linears)
        self.weights = nn.ParameterList(
            [nn.Parameter(torch.stack([a.weight.detach(), b.weight.detach()]))
             for a, b in zip(q1, q2, strict=True)])
        self.biases = nn.ParameterList(
            [nn.Parameter(torch.stack([a.bias.detach(), b.bias.detach()]))
             for a, b in zip(q1, q2, strict=True)])
        # (head, layer, the `Critic`'s parameter name, whether a bias), in the order of Critic.parameters()
        self.head_params: list[tuple[int, int, str, bool]] = []
        for h, (head, layers) in enumerate(zip(("q1_net", "q2_net"), linears, strict=True)):
            for i, (name, _) in enumerate(layers):
                self.head_params += [(h, i, f"{head}.{name}.weight", False),
                                     (h, i, f"{head}.{name}.bias", True)]

    def layers(self) -> list[Layer]:
        return list(zip(self.weights, self.biases, strict=True))

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sa = torch.cat([state, action], dim=1)
        q = mlp_apply(sa.expand(2, *sa.shape), self.layers())
        return q[0], q[1]

    def q1(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return mlp_apply(torch.cat([state, action], dim=1), [(w[0], b[0]) for w, b in self.layers()])

    def _stacked_index(self, layer: int, bias: bool) -> int:
        """The position in `parameters()` (weights..., biases...) of a layer's stacked weight or bias."""
        return layer + (len(self.weights) if bias else 0)

    def heads_state_dict(self) -> dict[str, torch.Tensor]:
        """This critic's state_dict as the `Critic`'s (the heads are views of the stacks)."""
        stacks = [*self.weights, *self.biases]
        return {name: stacks[self._stacked_index(i, bias)].detach()[h]
                for h, i, name, bias in self.head_params}

    def load_heads_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        stacked = {}
        for h, i, name, bias in self.head_params:
            stacked.setdefault(f"{'biases' if bias else 'weights'}.{i}", [None, None])[h] = state[name]
        self.load_state_dict({key: torch.stack(heads) for key, heads in stacked.items()})

    def heads_optimiser_state(self, optimiser_state: dict) -> dict:
        """An optimiser state_dict over `parameters()` as the same optimiser's over `Critic.parameters()`."""
        out = {}
        for j, (h, i, _, bias) in enumerate(self.head_params):
            state = optimiser_state["state"].get(self._stacked_index(i, bias))
            if state is not None:
                out[j] = {key: (value[h] if key != "step" else value).clone() for key, value in state.items()}
        n = len(self.head_params)
        groups = [{**g, "params": list(range(n))} for g in optimiser_state["param_groups"]]
        return {"state": out, "param_groups": groups}

    def stacked_optimiser_state(self, optimiser_state: dict) -> dict:
        """The inverse of `heads_optimiser_state`."""
        parts: dict[int, dict] = {}
        for j, (h, i, _, bias) in enumerate(self.head_params):
            state = optimiser_state["state"].get(j)
            if state is not None:
                part = parts.setdefault(self._stacked_index(i, bias), {"step": state["step"].clone()})
                for key, value in state.items():
                    if key != "step":
                        part.setdefault(key, [None, None])[h] = value
        out = {index: {key: value if key == "step" else torch.stack(value) for key, value in part.items()}
               for index, part in parts.items()}
        n = 2 * len(self.weights)
        groups = [{**g, "params": list(range(n))} for g in optimiser_state["param_groups"]]
        return {"state": out, "param_groups": groups}


@dataclass
class PolicyStepTensors:
    """Every tensor a policy step reads or writes, for K members, each with a leading member dimension.

    Layers are (weight, bias) pairs: the actor's and perturbation layer's (K, out, in) / (K, out); the twin
    critics' (2K, out, in) / (2K, out), member k's Q1 and Q2 at 2k and 2k + 1; the targets the same; the
    frozen decoder either one network shared by all members (2-D: one (K*B)-row matmul per layer) or one per
    member (3-D). The `*_grads` layers are where the backward pass writes the gradients: views, in the same
    member layout, of the `.grad` buffers attached to the optimisers' parameters (`actor_params`: the actor's
    then the perturbation layer's tensors in layer order; `critic_params`).
    """

    actor: list[Layer]
    perturbation: list[Layer]  # [] where there is no perturbation layer (epsilon = 0)
    critic: list[Layer]
    actor_target: list[Layer]
    perturbation_target: list[Layer]
    critic_target: list[Layer]
    decoder: list[Layer]
    actor_grads: list[Layer]
    perturbation_grads: list[Layer]
    critic_grads: list[Layer]
    actor_params: list[torch.Tensor]
    actor_param_grads: list[torch.Tensor]
    critic_params: list[torch.Tensor]
    critic_param_grads: list[torch.Tensor]

    @classmethod
    def build(cls, *, actor: list[Layer], perturbation: list[Layer], critic: list[Layer],
              actor_target: list[Layer], perturbation_target: list[Layer], critic_target: list[Layer],
              decoder: list[Layer]) -> PolicyStepTensors:
        """From the layers as the optimisers and modules hold them: one network's 2-D layers (one member) or
        stacks with a leading member dimension. Makes the gradient buffers."""
        actor_params = flatten_layers(actor) + flatten_layers(perturbation)
        critic_params = flatten_layers(critic)
        actor_param_grads = [torch.zeros_like(p) for p in actor_params]
        critic_param_grads = [torch.zeros_like(p) for p in critic_params]
        actor_grads = with_member_dim(pairs(actor_param_grads))
        return cls(actor=with_member_dim(actor), perturbation=with_member_dim(perturbation),
                   critic=with_member_dim(critic), actor_target=with_member_dim(actor_target),
                   perturbation_target=with_member_dim(perturbation_target),
                   critic_target=with_member_dim(critic_target), decoder=list(decoder),
                   actor_grads=actor_grads[:len(actor)], perturbation_grads=actor_grads[len(actor):],
                   critic_grads=with_member_dim(pairs(critic_param_grads)), actor_params=actor_params,
                   actor_param_grads=actor_param_grads, critic_params=critic_params,
                   critic_param_grads=critic_param_grads)


@dataclass(frozen=True)
class PolicyStepSettings:
    """The step's constants; `max_latent_action` and `epsilon` may differ per member ((K, 1, 1) tensors)."""

    max_action: float
    max_latent_action: float | torch.Tensor
    epsilon: float | torch.Tensor
    discount: float
    lmbda: float
    tau: float
    precision: str = "fp32"


class PolicyStepKernel:
    """One policy-phase step (critic update, actor update, Polyak averaging) for K independent members at once
    (`PolicyStepTensors`). Batches are (K, B, dim). Members never mix: each one's gradients are those of its
    own loss, as in a separate run.
    """

    def __init__(self, tensors: PolicyStepTensors, settings: PolicyStepSettings,
                 actor_optim: torch.optim.Optimizer, critic_optim: torch.optim.Optimizer):
        self.tensors, self.settings = tensors, settings
        t, precision = tensors, settings.precision
        self.has_perturbation = bool(t.perturbation)
        # The tensors the matmuls read: the parameters themselves, or their bf16 copies (`precision: bf16`)
        self.working_actor = WorkingCopy(flatten_layers(t.actor) + flatten_layers(t.perturbation), precision)
        self.working_critic = WorkingCopy(flatten_layers(t.critic), precision)
        self.target_tensors = (flatten_layers(t.actor_target) + flatten_layers(t.perturbation_target)
                               + flatten_layers(t.critic_target))
        self.source_tensors = (flatten_layers(t.actor) + flatten_layers(t.perturbation)
                               + flatten_layers(t.critic))
        self.working_targets = WorkingCopy(self.target_tensors, precision)
        self.working_decoder = WorkingCopy(flatten_layers(t.decoder), precision)
        self.n_actor, self.n_perturbation = len(t.actor), len(t.perturbation)
        self.actor_optim, self.critic_optim = actor_optim, critic_optim
        self.actor_step, self.critic_step = AdamStep(actor_optim), AdamStep(critic_optim)

    def refresh(self) -> None:
        """After parameters were changed from outside (load_state_dict): refresh the bf16 copies."""
        for working in (self.working_actor, self.working_critic, self.working_targets):
            working.refresh()

    @staticmethod
    def _twin_input(x: torch.Tensor) -> torch.Tensor:
        """(K, B, d) -> (2K, B, d): each member's rows for its Q1 and its Q2."""
        k, b, d = x.shape
        return x.unsqueeze(1).expand(k, 2, b, d).reshape(2 * k, b, d)

    def step(self, state, action, reward, next_state,
             not_done) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(critic_loss, actor_loss, q1_mean), each of shape (K,)."""
        k, b, state_dim = state.shape
        cfg, t = self.settings, self.tensors
        max_action, max_latent_action, epsilon = cfg.max_action, cfg.max_latent_action, cfg.epsilon
        n_actor, n_pert = self.n_actor, self.n_perturbation
        decoder = pairs(self.working_decoder.tensors)
        # ---- critic target: y = r + not_done * discount * (lmbda min + (1 - lmbda) max)(Q'(s', pi'(s')))
        targets = pairs(self.working_targets.tensors)
        actor_target, pert_target = targets[:n_actor], targets[n_actor:n_actor + n_pert]
        critic_target_layers = targets[n_actor + n_pert:]
        next_latent = max_latent_action * torch.tanh(mlp_forward(next_state, actor_target)[-1].float())
        # The actor's forward pass does not depend on the critic update, so it runs here, and the frozen
        # decoder decodes the target's and the actor's latents in one pass of 2B rows per member (one
        # product per layer instead of two: the decoder's 750x750 layer is a third of the step's arithmetic).
        working_actor = pairs(self.working_actor.tensors)
        actor, pert = working_actor[:n_actor], working_actor[n_actor:n_actor + n_pert]
        actor_acts = mlp_forward(state, actor)
        latent_tanh = torch.tanh(actor_acts[-1].float())  # z = max_latent_action * latent_tanh
        decoder_input = torch.cat([torch.cat([next_state, next_latent], -1),
                                   torch.cat([state, max_latent_action * latent_tanh], -1)], dim=1)
        decoder_acts = mlp_forward(decoder_input, decoder)
        decoder_tanh = torch.tanh(decoder_acts[-1].float())
        next_action, decoded_tanh = max_action * decoder_tanh[:, :b], decoder_tanh[:, b:]
        actor_decoder_acts = [x[:, b:] for x in decoder_acts]  # the actor's half, for its backward pass
        if self.has_perturbation:
            xi_pre = mlp_forward(torch.cat([next_state, next_action], -1), pert_target)[-1]
            xi = epsilon * torch.tanh(xi_pre.float())
            next_action = (next_action + xi).clamp(-max_action, max_action)
        target_input = self._twin_input(torch.cat([next_state, next_action], -1))
        target_q = mlp_forward(target_input, critic_target_layers)[-1].float().view(k, 2, b, 1)
        y = critic_target(reward, not_done, target_q[:, 0], target_q[:, 1], cfg.discount, cfg.lmbda)
        # ---- critic: sum of the two MSEs, gradients straight into the critic's buffers
        critic = pairs(self.working_critic.tensors)
        critic_acts = mlp_forward(self._twin_input(torch.cat([state, action], -1)), critic)
        current_q = critic_acts[-1].float().view(k, 2, b, 1)
        q_error = current_q - y.unsqueeze(1)
        critic_loss = (q_error * q_error).mean(dim=(2, 3)).sum(dim=1)
        mlp_backward(critic_acts, critic, (q_error * (2.0 / b)).view(2 * k, b, 1), t.critic_grads,
                     need_input_grad=False)
        attach_grads(t.critic_params, t.critic_param_grads)
        self.critic_step()
        self.working_critic.refresh()
        # ---- actor: -Q1(s, pi(s)) with the updated critic, through the frozen decoder
        policy_action = max_action * decoded_tanh
        if self.has_perturbation:
            pert_acts = mlp_forward(torch.cat([state, policy_action], -1), pert)
            xi_tanh = torch.tanh(pert_acts[-1].float())
            unclipped = policy_action + epsilon * xi_tanh
            policy_action = unclipped.clamp(-max_action, max_action)
        q1_layers = [(w.view(k, 2, *w.shape[1:])[:, 0], bias.view(k, 2, -1)[:, 0]) for w, bias in critic]
        q1_acts = mlp_forward(torch.cat([state, policy_action], -1), q1_layers)
        actor_loss = -q1_acts[-1].float().mean(dim=(1, 2))
        d_q1 = torch.full((k, b, 1), -1.0 / b, device=state.device)
        d_action = mlp_backward(q1_acts, q1_layers, d_q1, None, need_input_grad=True)[..., state_dim:]
        if self.has_perturbation:
            d_unclipped = torch.where((unclipped >= -max_action) & (unclipped <= max_action), d_action, 0.0)
            d_xi_pre = _aten.tanh_backward(d_unclipped * epsilon, xi_tanh)
            d_action = d_unclipped + mlp_backward(pert_acts, pert, d_xi_pre, t.perturbation_grads,
                                                  need_input_grad=True)[..., state_dim:]
        d_decoded_pre = _aten.tanh_backward(d_action * max_action, decoded_tanh)
        d_latent = mlp_backward(actor_decoder_acts, decoder, d_decoded_pre, None,
                                need_input_grad=True)[..., state_dim:]
        d_actor_pre = _aten.tanh_backward(d_latent * max_latent_action, latent_tanh)
        mlp_backward(actor_acts, actor, d_actor_pre, t.actor_grads, need_input_grad=False)
        attach_grads(t.actor_params, t.actor_param_grads)
        self.actor_step()
        self.working_actor.refresh()
        # ---- targets
        torch._foreach_lerp_(self.target_tensors, self.source_tensors, cfg.tau)
        self.working_targets.refresh()
        return critic_loss, actor_loss, current_q[:, 0].mean(dim=(1, 2))


class FastPolicyTrainer(PolicyTrainer):
    """`PolicyTrainer` with the hand-written step (a `PolicyStepKernel` of one member) and the critics as
    `StackedCritic`s; `reference_update` runs the readable update on the same state."""

    def __init__(self, cvae: CVAE, state_dim: int, action_dim: int, policy, perturbation):
        super().__init__(cvae, state_dim, action_dim, policy, perturbation)  # the reference's draws
        self.critic = StackedCritic(self.critic)
        self.critic_target = StackedCritic(self.critic_target).requires_grad_(False)
        self.critic_optim = make_adam(self.critic.parameters(), policy.critic_lr)
        self.kernel = self._make_kernel()

    def _make_kernel(self) -> PolicyStepKernel:
        pol, tgt = self.policy, self.policy_target
        no_pert = pol.perturbation is None
        tensors = PolicyStepTensors.build(
            actor=linear_layers(pol.actor), perturbation=[] if no_pert else linear_layers(pol.perturbation),
            critic=self.critic.layers(), actor_target=linear_layers(tgt.actor),
            perturbation_target=[] if no_pert else linear_layers(tgt.perturbation),
            critic_target=self.critic_target.layers(), decoder=linear_layers(self.cvae.decoder))
        settings = PolicyStepSettings(
            max_action=self.cvae.max_action, max_latent_action=pol.actor.max_latent_action,
            epsilon=0.0 if no_pert else pol.perturbation.epsilon, discount=self.discount, lmbda=self.lmbda,
            tau=self.tau, precision=self.precision)
        return PolicyStepKernel(tensors, settings, self.actor_optim, self.critic_optim)

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        with torch.no_grad(), matmul_mode(self.precision):
            c, a, q = self.kernel.step(*(x.unsqueeze(0) for x in batch))
        return {"train/critic_loss": c[0], "train/actor_loss": a[0], "train/q1_mean": q[0]}

    def reference_update(self, batch: Batch) -> dict[str, torch.Tensor]:
        out = super().update(batch)
        self.kernel.refresh()
        return out

    def state_dict(self) -> dict:
        """The reference trainer's layout (the critics as two networks), whichever implementation resumes."""
        state = super().state_dict()
        state["critic"] = self.critic.heads_state_dict()
        state["critic_target"] = self.critic_target.heads_state_dict()
        state["critic_optim"] = self.critic.heads_optimiser_state(state["critic_optim"])
        return state

    def load_state_dict(self, state: dict) -> None:
        self.policy.load_state_dict(state["policy"])
        self.policy_target.load_state_dict(state["policy_target"])
        self.critic.load_heads_state_dict(state["critic"])
        self.critic_target.load_heads_state_dict(state["critic_target"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(self.critic.stacked_optimiser_state(state["critic_optim"]))
        self.kernel.refresh()
