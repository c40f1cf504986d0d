"""Several policy-phase runs trained as one stacked model (Figure 6's max latent actions on one CVAE, seeds).

Every member runs exactly the computation of a separate run (same initialisation, same batches, same updates
up to floating-point order): the members' parameters are stacked along a leading dimension and the step runs
as batched matmuls (`PolicyStepKernel`), with one (K*B)-row pass through a decoder the members share.
"""

from __future__ import annotations

import torch

from plas.algo.fast.kernels import flatten_layers, linear_layers, pairs
from plas.algo.fast.policy import FastPolicyTrainer, PolicyStepKernel, PolicyStepSettings, PolicyStepTensors
from plas.algo.plas import make_adam
from plas.algo.precision import matmul_mode
from plas.data.batch import Batch


class BatchedPolicyTrainer:
    """K FastPolicyTrainers trained as one: their parameters become views into stacked (K, ...) tensors (so
    each member's modules, evaluation and state_dict keep working), one optimiser per role updates the stack.

    Members must be freshly built (no optimiser steps yet), or all loaded from checkpoints of one step (a
    resumed batched phase: their Adam states are stacked too), and agree on sizes, learning rates, discount,
    tau, lmbda, max_action, precision and whether a perturbation layer exists.
    """

    def __init__(self, members: list[FastPolicyTrainer]):
        if not members:
            raise ValueError("BatchedPolicyTrainer needs at least one member")
        self.members = members
        m0 = members[0]
        trained = [bool(m.actor_optim.state or m.critic_optim.state) for m in members]
        if any(trained) and not all(trained):
            odd, first = trained.index(not trained[0]), "trained" if trained[0] else "fresh"
            other = "fresh" if trained[0] else "trained"
            raise ValueError(f"member {odd} is {other}, member 0 {first}: batch members must all be fresh or "
                             "all resume from checkpoints of one step")
        for i, m in enumerate(members):
            for attr in ("discount", "tau", "lmbda", "precision"):
                if getattr(m, attr) != getattr(m0, attr):
                    raise ValueError(f"member {i} has {attr}={getattr(m, attr)}, "
                                     f"member 0 has {getattr(m0, attr)}")
            if (m.policy.perturbation is None) != (m0.policy.perturbation is None):
                raise ValueError(f"member {i}: either all members have a perturbation layer (epsilon > 0) "
                                 "or none")
            if m.cvae.max_action != m0.cvae.max_action:
                raise ValueError(f"member {i} has max_action {m.cvae.max_action}, "
                                 f"member 0 {m0.cvae.max_action}")
            for name, a, b in (("actor", m.actor_optim, m0.actor_optim),
                               ("critic", m.critic_optim, m0.critic_optim)):
                if a.param_groups[0]["lr"] != b.param_groups[0]["lr"]:
                    raise ValueError(f"member {i} has another {name} learning rate than member 0")
        self.k = len(members)
        # from here on the members' tensors are views into the stacks; their own update() is rebuilt on them
        device = next(m0.critic.parameters()).device
        has_pert = m0.policy.perturbation is not None

        def stack(per_member: list[list[torch.Tensor]], twin: bool = False, param: bool = True):
            """Layer-ordered tensors of every member -> stacked tensors; members' tensors become views."""
            out = []
            for i in range(len(per_member[0])):
                parts = [pm[i] for pm in per_member]
                if any(p.shape != parts[0].shape for p in parts):
                    raise ValueError(f"members' networks differ in size ({[tuple(p.shape) for p in parts]})")
                s = (torch.cat if twin else torch.stack)([p.detach() for p in parts]).contiguous()
                s = torch.nn.Parameter(s) if param else s
                for k, p in enumerate(parts):
                    p.data = s.data[2 * k:2 * k + 2] if twin else s.data[k]
                out.append(s)
            return out

        actor = stack([flatten_layers(linear_layers(m.policy.actor)) for m in members])
        t_actor = stack([flatten_layers(linear_layers(m.policy_target.actor)) for m in members], param=False)
        pert, t_pert = [], []
        if has_pert:
            pert = stack([flatten_layers(linear_layers(m.policy.perturbation)) for m in members])
            t_pert = stack([flatten_layers(linear_layers(m.policy_target.perturbation)) for m in members],
                           param=False)
        critic = stack([flatten_layers(m.critic.layers()) for m in members], twin=True)
        t_critic = stack([flatten_layers(m.critic_target.layers()) for m in members], twin=True, param=False)
        # One CVAE object shared by all members (the usual case: same data, CVAE settings and seed): one
        # (K*B)-row matmul per decoder layer. Otherwise the decoders are stacked too (frozen: plain copies).
        self.shared_decoder = all(m.cvae is m0.cvae for m in members)
        if self.shared_decoder:
            decoder = linear_layers(m0.cvae.decoder)
        else:
            decoder = pairs([torch.stack(ts).contiguous() for ts in
                              zip(*[flatten_layers(linear_layers(m.cvae.decoder)) for m in members],
                                  strict=True)])
        self.actor_optim = make_adam(actor + pert, m0.actor_optim.param_groups[0]["lr"])
        self.critic_optim = make_adam(critic, m0.critic_optim.param_groups[0]["lr"])

        def per_member(values):
            return torch.tensor(values, dtype=torch.float32, device=device).view(-1, 1, 1)

        tensors = PolicyStepTensors.build(actor=pairs(actor), perturbation=pairs(pert), critic=pairs(critic),
                                          actor_target=pairs(t_actor), perturbation_target=pairs(t_pert),
                                          critic_target=pairs(t_critic), decoder=decoder)
        self.actor_params, self.critic_params = tensors.actor_params, tensors.critic_params
        settings = PolicyStepSettings(
            max_action=m0.cvae.max_action,
            max_latent_action=per_member([m.policy.actor.max_latent_action for m in members]),
            epsilon=per_member([m.policy.perturbation.epsilon for m in members]) if has_pert else 0.0,
            discount=m0.discount, lmbda=m0.lmbda, tau=m0.tau, precision=m0.precision)
        if all(trained):  # before the kernel is built on the optimisers
            self._stack_optimizer_states()
        self.kernel = PolicyStepKernel(tensors, settings, self.actor_optim, self.critic_optim)
        for m in members:  # their single-member kernels point at the old storage: rebuild them on the views
            m.kernel = m._make_kernel()

    @staticmethod
    def stack_batches(batches: list[Batch]) -> Batch:
        return Batch(*(torch.stack(xs) for xs in zip(*batches, strict=True)))

    def update(self, batch: Batch | list[Batch]) -> dict[str, torch.Tensor]:
        """One step for every member; `batch` holds (K, B, dim) tensors (or is a list of K Batches).
        Returns (K,) tensors: member k's losses are those its own run would log."""
        if isinstance(batch, list):
            batch = self.stack_batches(batch)
        with torch.no_grad(), matmul_mode(self.members[0].precision):
            c, a, q = self.kernel.step(*batch)
        return {"train/critic_loss": c, "train/actor_loss": a, "train/q1_mean": q}

    def _roles(self):
        """(role, the stacked optimiser, its stacked parameters, whether members' tensors are twin pairs)."""
        return (("actor", self.actor_optim, self.actor_params, False),
                ("critic", self.critic_optim, self.critic_params, True))

    def _member_params(self, k: int, role: str) -> list[torch.Tensor]:
        """Member k's parameters of a role, in the order of the stacked ones."""
        m = self.members[k]
        if role == "critic":
            return flatten_layers(m.critic.layers())
        params = flatten_layers(linear_layers(m.policy.actor))
        if m.policy.perturbation is not None:
            params += flatten_layers(linear_layers(m.policy.perturbation))
        return params

    def _stack_optimizer_states(self) -> None:
        """Members loaded from checkpoints: their own Adam states become the stacked optimisers' (the inverse
        of sync_optimizers), so the next step is the one each member's own run would take."""
        for role, stacked_optim, stacked, twin in self._roles():
            member_params = [self._member_params(k, role) for k in range(self.k)]
            for i, sp in enumerate(stacked):
                states = [(m.actor_optim if role == "actor" else m.critic_optim).state.get(ps[i])
                          for m, ps in zip(self.members, member_params, strict=True)]
                if not any(states):
                    continue
                steps = {float(st["step"]) for st in states if st}
                if not all(states) or len(steps) > 1:
                    raise ValueError(f"the members' {role} optimiser states are not of one step "
                                     f"({sorted(steps)}); batch members must resume from one step")
                join = torch.cat if twin else torch.stack
                moments = {key: join([st[key] for st in states]).contiguous()
                           for key in ("exp_avg", "exp_avg_sq")}
                stacked_optim.state[sp] = {"step": states[0]["step"].clone(), **moments}

    def _member_states(self, k: int):
        """(role, member k's parameter, its slice of the stacked Adam state) for each parameter with one."""
        for role, stacked_optim, stacked, twin in self._roles():
            for sp, p in zip(stacked, self._member_params(k, role), strict=True):
                st = stacked_optim.state.get(sp)
                if st:
                    sl = slice(2 * k, 2 * k + 2) if twin else k
                    yield role, p, {"step": st["step"], "exp_avg": st["exp_avg"][sl],
                                    "exp_avg_sq": st["exp_avg_sq"][sl]}

    def member_tensors(self, k: int) -> dict[str, torch.Tensor]:
        """Member k's state by name, as `named_tensors()` of a separate run names it: its networks (views into
        the stacks) and its slices of the stacked optimiser states (the divergence check of one member)."""
        m = self.members[k]
        names = {id(p): n for prefix, module in (("policy", m.policy), ("critic", m.critic))
                 for n, p in module.named_parameters(prefix=prefix)}
        out = {n: t for n, t in m.named_tensors().items() if " " not in n}  # parameters; optimisers' below
        for role, p, state in self._member_states(k):
            for key in ("exp_avg", "exp_avg_sq"):
                out[f"{role} optimiser {key} of {names.get(id(p), tuple(p.shape))}"] = state[key]
        return out

    def sync_optimizers(self) -> None:
        """Copy the stacked Adam states into each member's own optimiser, so `member.state_dict()` is the
        checkpoint a separate run would have written."""
        for k, m in enumerate(self.members):
            for role, p, state in self._member_states(k):
                optim = m.actor_optim if role == "actor" else m.critic_optim
                optim.state[p] = {key: value.clone() for key, value in state.items()}


def own_storage(obj):
    """Tensors cloned: a member's tensors are views into the stacks, and torch.save writes a view's whole
    storage (every member's weights) otherwise."""
    if torch.is_tensor(obj):
        return obj.clone()
    if isinstance(obj, dict):
        return {k: own_storage(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [own_storage(v) for v in obj]
    return obj
