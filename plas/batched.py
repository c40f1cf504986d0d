"""Several PLAS policies trained in one process as one batched model (e.g. Figure 6's four max latent actions
on one CVAE, or several seeds), each member written as an ordinary run directory (docs/OUTPUTS.md).

    plas-batched --members policy.max_latent_action=0.5,1,2,3 --out outputs/batched/fig6 dataset=hopper-medium
    python -m plas.batched --members seed=0,1,2 --out DIR [Hydra overrides...]

Every member runs exactly the computation of a separate `plas` run (same initialisation, same batches, same
updates up to floating-point order): the members' parameters are stacked along a leading dimension and the
policy-phase step runs as batched matmuls (`plas.algorithm.PolicyKernel`), with one (K*B)-row pass through a
CVAE decoder that members share. Members may differ in `seed`, `policy.max_latent_action` and
`perturbation.epsilon` (all zero or all positive); everything else must agree.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from plas.algorithm import (
    Batch,
    PolicyKernel,
    PolicyTrainer,
    _flat,
    _grad_buffers,
    _pairs,
    linear_layers,
    make_adam,
)
from plas.data import TensorBuffer

VARYING = ("seed", "policy.max_latent_action", "perturbation.epsilon")


class BatchedPolicyTrainer:
    """K PolicyTrainers trained as one: their parameters become views into stacked (K, ...) tensors (so each
    member's modules, evaluation and state_dict keep working), one optimiser per role updates the stack.

    Members must be freshly built (no optimiser steps yet) and agree on sizes, learning rates, discount,
    tau, lmbda, max_action, precision and whether a perturbation layer exists.
    """

    def __init__(self, members: list[PolicyTrainer]):
        if not members:
            raise ValueError("BatchedPolicyTrainer needs at least one member")
        self.members = members
        m0 = members[0]
        for i, m in enumerate(members):
            if m.actor_optim.state or m.critic_optim.state:
                raise ValueError(f"member {i} has already been trained; batch members must be fresh")
            for attr in ("discount", "tau", "lmbda", "precision"):
                if getattr(m, attr) != getattr(m0, attr):
                    raise ValueError(f"member {i} has {attr}={getattr(m, attr)}, member 0 has {getattr(m0, attr)}")
            if (m.policy.perturbation is None) != (m0.policy.perturbation is None):
                raise ValueError(f"member {i}: either all members have a perturbation layer (epsilon > 0) or none")
            if m.cvae.max_action != m0.cvae.max_action:
                raise ValueError(f"member {i} has max_action {m.cvae.max_action}, member 0 {m0.cvae.max_action}")
            for name, a, b in (("actor", m.actor_optim, m0.actor_optim), ("critic", m.critic_optim, m0.critic_optim)):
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

        actor = stack([_flat(linear_layers(m.policy.actor)) for m in members])
        t_actor = stack([_flat(linear_layers(m.policy_target.actor)) for m in members], param=False)
        pert = stack([_flat(linear_layers(m.policy.perturbation)) for m in members]) if has_pert else []
        t_pert = (stack([_flat(linear_layers(m.policy_target.perturbation)) for m in members], param=False)
                  if has_pert else [])
        critic = stack([_flat(m.critic.layers()) for m in members], twin=True)
        t_critic = stack([_flat(m.critic_target.layers()) for m in members], twin=True, param=False)
        # One CVAE object shared by all members (the usual case: same data, CVAE settings and seed): one
        # (K*B)-row matmul per decoder layer. Otherwise the decoders are stacked too (frozen: plain copies).
        self.shared_decoder = all(m.cvae is m0.cvae for m in members)
        if self.shared_decoder:
            decoder = linear_layers(m0.cvae.decoder)
        else:
            decoder = _pairs([torch.stack(ts).contiguous() for ts in
                              zip(*[_flat(linear_layers(m.cvae.decoder)) for m in members], strict=True)])
        self.actor_params, self.critic_params = actor + pert, critic
        a_grads, c_grads = _grad_buffers(self.actor_params), _grad_buffers(critic)
        self.actor_optim = make_adam(self.actor_params, m0.actor_optim.param_groups[0]["lr"])
        self.critic_optim = make_adam(critic, m0.critic_optim.param_groups[0]["lr"])
        n_actor = len(actor) // 2

        def per_member(values):
            return torch.tensor(values, dtype=torch.float32, device=device).view(-1, 1, 1)

        self.kernel = PolicyKernel(
            actor=_pairs(actor), actor_grads=_pairs(a_grads)[:n_actor],
            perturbation=_pairs(pert) if has_pert else None,
            perturbation_grads=_pairs(a_grads)[n_actor:] if has_pert else None,
            critic=_pairs(critic), critic_grads=_pairs(c_grads),
            actor_target=_pairs(t_actor), perturbation_target=_pairs(t_pert) if has_pert else None,
            critic_target_=_pairs(t_critic), decoder=decoder, max_action=m0.cvae.max_action,
            max_latent_action=per_member([m.policy.actor.max_latent_action for m in members]),
            epsilon=per_member([m.policy.perturbation.epsilon for m in members]) if has_pert else 0.0,
            discount=m0.discount, lmbda=m0.lmbda, tau=m0.tau, actor_optim=self.actor_optim,
            critic_optim=self.critic_optim, actor_params=self.actor_params, actor_param_grads=a_grads,
            critic_params=critic, critic_param_grads=c_grads, precision=m0.precision)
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
        with torch.no_grad():
            c, a, q = self.kernel.step(*batch)
        return {"train/critic_loss": c, "train/actor_loss": a, "train/q1_mean": q}

    def sync_optimizers(self) -> None:
        """Copy the stacked Adam states into each member's own optimiser, so `member.state_dict()` is the
        checkpoint a separate run would have written."""
        for stacked_optim, role in ((self.actor_optim, "actor"), (self.critic_optim, "critic")):
            twin = role == "critic"
            stacked = self.actor_params if role == "actor" else self.critic_params
            for k, m in enumerate(self.members):
                params = (_flat(linear_layers(m.policy.actor)) +
                          (_flat(linear_layers(m.policy.perturbation)) if m.policy.perturbation is not None else [])
                          if role == "actor" else _flat(m.critic.layers()))
                optim = m.actor_optim if role == "actor" else m.critic_optim
                for sp, p in zip(stacked, params, strict=True):
                    st = stacked_optim.state.get(sp)
                    if not st:
                        continue
                    sl = slice(2 * k, 2 * k + 2) if twin else k
                    optim.state[p] = {"step": st["step"].clone(), "exp_avg": st["exp_avg"][sl].clone(),
                                      "exp_avg_sq": st["exp_avg_sq"][sl].clone()}


def sample_members(buffer: TensorBuffer, generators: list[torch.Generator], batch_size: int) -> Batch:
    """Member k's batch is exactly what `buffer.sample` would draw with generator k; one gather for all."""
    n = len(buffer)
    idx = torch.cat([torch.randint(0, n, (batch_size,), device=buffer.device, generator=g) for g in generators])
    rows = buffer.table.index_select(0, idx).view(len(generators), batch_size, -1)
    return Batch(*torch.split(rows, buffer._splits, dim=2))


def _own_storage(obj):
    """Tensors cloned: a member's tensors are views into the stacks, and torch.save writes a view's whole
    storage (every member's weights) otherwise."""
    if torch.is_tensor(obj):
        return obj.clone()
    if isinstance(obj, dict):
        return {k: _own_storage(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_own_storage(v) for v in obj]
    return obj


# ---- the batched run: several ordinary run directories from one process ------------------------------------
def _member_overrides(spec: list[str]) -> list[list[str]]:
    """['seed=0,1', 'policy.max_latent_action=1,2'] -> zipped member overrides (lists of equal length, or 1)."""
    keys, values = [], []
    for item in spec:
        key, sep, vals = item.partition("=")
        if not sep or not vals:
            raise SystemExit(f"plas-batched: error: --members expects key=v1,v2,..., got '{item}'")
        if key not in VARYING:
            raise SystemExit(f"plas-batched: error: members may differ only in {', '.join(VARYING)}, not '{key}'")
        keys.append(key)
        values.append(vals.split(","))
    n = max(len(v) for v in values)
    for key, v in zip(keys, values, strict=True):
        if len(v) not in (1, n):
            raise SystemExit(f"plas-batched: error: --members {key} has {len(v)} values, others have {n}")
    return [[f"{key}={v[i if len(v) > 1 else 0]}" for key, v in zip(keys, values, strict=True)] for i in range(n)]


def _check_members(cfgs: list[DictConfig]) -> None:
    def strip(cfg):
        c = OmegaConf.to_container(cfg, resolve=True)
        c.pop("seed")
        c["policy"].pop("max_latent_action")
        eps = c["perturbation"].pop("epsilon")
        c["perturbation"]["enabled"] = eps > 0
        c.pop("hydra", None)
        return c

    base = strip(cfgs[0])
    for i, cfg in enumerate(cfgs[1:], 1):
        other = strip(cfg)
        if other != base:
            diff = sorted(k for k in set(base) | set(other) if base.get(k) != other.get(k))
            raise SystemExit(f"plas-batched: error: member {i} differs from member 0 in {', '.join(diff)} "
                             f"(members may differ only in {', '.join(VARYING)}; epsilon all 0 or all > 0)")


def compose_members(overrides: list[str], member_spec: list[str]) -> tuple[list[DictConfig], list[list[str]]]:
    from hydra import compose, initialize_config_dir

    from plas.app import CONFIG_DIR

    members = _member_overrides(member_spec)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfgs = [compose(config_name="config", overrides=overrides + m) for m in members]
    _check_members(cfgs)
    return cfgs, members


def run_batched(cfgs: list[DictConfig], run_dirs: list[Path], overrides: list[list[str]] | None = None) -> list[dict]:
    """Train the members together; member k's directory gets the files of an ordinary run (no resume of an
    interrupted batched policy phase: it starts again; the CVAE phase resumes/reuses through the cache)."""
    from plas.evaluation import Evaluator
    from plas.runner import Diverged, Prepared, Run, _floats
    from plas.utils import flush_denormals, set_seed

    prepared = Prepared(cfgs[0])  # validates member 0; the others differ only in seed / mla / epsilon
    if cfgs[0].flush_denormals:
        flush_denormals(True)  # process-wide; see plas.utils.flush_denormals
    runs = []
    for k, (cfg, d) in enumerate(zip(cfgs, run_dirs, strict=True)):
        d = Path(d)
        (d / ".hydra").mkdir(parents=True, exist_ok=True)
        (d / "checkpoints").mkdir(exist_ok=True)
        OmegaConf.save(cfg, d / ".hydra" / "config.yaml", resolve=False)
        OmegaConf.save(OmegaConf.create(overrides[k] if overrides else []), d / ".hydra" / "overrides.yaml")
        runs.append(Run(cfg, d, prepared))
    for r in runs:
        r.summary("running", [], None, 0)
    c0 = cfgs[0]
    device = runs[0].device
    buffer = TensorBuffer.from_transitions(prepared.data, device=device, seed=int(c0.seed))
    cvaes, keys, reused, trainers, gens = {}, [], [], [], []
    for r, cfg in zip(runs, cfgs, strict=True):
        seed = int(cfg.seed)
        set_seed(seed)  # what a separate run's execute() does before its CVAE phase
        buffer.generator.manual_seed(seed)
        cvae, was_reused, key = r.cvae_phase(buffer)
        cvae = cvaes.setdefault(key, cvae)  # members with the same CVAE key share one decoder in memory
        keys.append(key)
        reused.append(was_reused)
        set_seed(seed + 1)
        pc, d = cfg.policy, prepared.data
        trainers.append(PolicyTrainer(cvae, d.obs_dim, d.action_dim, hidden=list(pc.hidden),
                                      perturbation_hidden=list(cfg.perturbation.hidden),
                                      max_latent_action=pc.max_latent_action, epsilon=cfg.perturbation.epsilon,
                                      actor_lr=pc.actor_lr, critic_lr=pc.critic_lr, discount=pc.discount,
                                      tau=pc.tau, lmbda=pc.lmbda, precision=str(pc.precision)))
        gens.append(torch.Generator(device=device).manual_seed(seed + 1))
    batched = BatchedPolicyTrainer(trainers)
    evaluators = [Evaluator(str(c.dataset.env_id), int(c.eval.episodes), int(c.seed), device,
                            c.dataset.get("max_episode_steps")) if prepared.evaluate else None for c in cfgs]
    steps, bs = int(c0.policy.steps), int(c0.policy.batch_size)
    log_every, eval_every = int(c0.log.every), int(c0.eval.every)
    evals: list[list[dict]] = [[] for _ in runs]
    status = ["running"] * len(runs)
    errors: list[str | None] = [None] * len(runs)
    done = [0] * len(runs)
    start = time.time()
    print(f"[plas] batched policy phase: {len(runs)} members, {steps} steps, "
          f"{'one shared' if batched.shared_decoder else 'stacked'} decoder", flush=True)
    for step in range(1, steps + 1):
        metrics = batched.update(sample_members(buffer, gens, bs))
        if step % log_every == 0 or step == steps:
            per_member = [_floats({key: v[k] for key, v in metrics.items()}) for k in range(len(runs))]
            for k, values in enumerate(per_member):
                if status[k] != "running":
                    continue
                if not all(math.isfinite(v) for v in values.values()):
                    status[k], errors[k] = "diverged", str(Diverged(
                        f"policy phase diverged at step {step}: {values}"))
                    print(f"[plas] member {k}: {errors[k]}", flush=True)
                    continue
                runs[k].log({"phase": "policy", "step": step, **values})
        if step % eval_every == 0 or step == steps:
            for k, (r, ev) in enumerate(zip(runs, evaluators, strict=True)):
                if status[k] != "running":
                    continue
                done[k] = step
                if ev is None:
                    continue
                returns = ev(trainers[k].policy)
                evals[k].append({"step": step, "return_mean": float(returns.mean()),
                                 "return_std": float(returns.std()),
                                 "normalized_score": r.p.normalize(float(returns.mean())),
                                 "episodes": len(returns), "wall_seconds": round(time.time() - r.start, 3)})
                r.write_eval_csv(evals[k])
            print(f"[plas] batched step {step}/{steps} ({step / (time.time() - start):.0f} steps/s)", flush=True)
    batched.sync_optimizers()
    summaries = []
    for k, r in enumerate(runs):
        t = trainers[k]
        if status[k] == "running":
            torch.save({"trainer": _own_storage(t.state_dict()), "step": steps, "evals": evals[k],
                        "generator": gens[k].get_state(), "torch_rng": torch.get_rng_state()},
                       r.ckpt_path)
            torch.save(_own_storage(t.policy.state_dict()), r.run_dir / "checkpoints" / "final_policy.pt")
            done[k] = steps
            status[k] = "completed"
        summaries.append(r.summary(status[k], evals[k], reused[k], done[k], errors[k], keys[k]))
    for ev in evaluators:
        if ev is not None:
            ev.close()
    return summaries


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="plas-batched", description=__doc__.splitlines()[0])
    parser.add_argument("--members", action="append", required=True, metavar="KEY=V1,V2,...",
                        help=f"the setting(s) the members differ in: {', '.join(VARYING)} (repeat to zip several)")
    parser.add_argument("--out", required=True, help="directory; member k's run directory is OUT/<k>")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides shared by every member")
    args = parser.parse_args(argv)
    from plas.data import DatasetError
    from plas.settings import SettingError

    try:
        cfgs, members = compose_members(args.overrides, args.members)
    except SystemExit as e:  # our one-line refusals carry their message; exit 2 like `plas`
        if isinstance(e.code, str):
            print(e.code, file=sys.stderr)
            sys.exit(2)
        raise
    out = Path(args.out)
    dirs = [out / str(k) for k in range(len(cfgs))]
    try:
        summaries = run_batched(cfgs, dirs, [args.overrides + m for m in members])
    except (SettingError, DatasetError) as e:
        print(f"plas-batched: error: {e}", file=sys.stderr)
        sys.exit(2)
    for d, m, s in zip(dirs, members, summaries, strict=True):
        score = s.get("final_normalized_score")
        print(f"[plas] {' '.join(m)}: {s['status']}, final return {s['final_return']}, normalized score "
              f"{score if score is None else round(score, 2)}; results in {d}", flush=True)


if __name__ == "__main__":
    main()
