"""Several PLAS runs trained in one process as one batched model (e.g. Figure 6's four max latent actions on one
CVAE, or several seeds), each member written as an ordinary run directory (docs/OUTPUTS.md).

    plas-batched --members policy.max_latent_action=0.5,1,2,3 --out outputs/batched/fig6 dataset=hopper-medium

Every member runs exactly the computation of a separate `plas` run (same initialisation, same batches, same
updates up to floating-point order; `plas.algo.fast.batched`). Members may differ in `seed`,
`policy.max_latent_action` and `perturbation.epsilon` (all zero or all positive); everything else must agree.
The policy phase goes through the same loop as a single run (`plas.train.loop`), with per-member logging,
divergence checks and evaluations.
"""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from plas.algo.fast.batched import BatchedPolicyTrainer, own_storage
from plas.algo.fast.policy import FastPolicyTrainer
from plas.config import VARYING, compose  # (VARYING: the settings plas-batched members may differ in)
from plas.data.batch import TensorBuffer
from plas.train.console import console_log
from plas.train.interrupt import Interrupted
from plas.train.loop import Diverged, check_finite, check_tensors, train_loop
from plas.train.modes import check_device_settings, step_function
from plas.train.prepare import RunInputs
from plas.train.run_dir import CONSOLE, read_summary
from plas.train.runner import Run, check_cache_dir, evaluation_row, make_evaluator, policy_checkpoint
from plas.utils import flush_denormals, resolve_device, set_seed


def member_overrides(spec: list[str]) -> list[list[str]]:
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


def check_members(cfgs: list[DictConfig]) -> None:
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
    # Two members of one seed, max latent action and epsilon are one run trained twice (the same numbers twice,
    # counted as two seeds nowhere, but costing a member's time): refused.
    seen: dict[tuple, int] = {}
    for i, cfg in enumerate(cfgs):
        same = seen.setdefault((int(cfg.seed), float(cfg.policy.max_latent_action),
                                float(cfg.perturbation.epsilon)), i)
        if same != i:
            raise SystemExit(f"plas-batched: error: members {same} and {i} are the same run (seed {cfg.seed}, max "
                             f"latent action {cfg.policy.max_latent_action}, epsilon {cfg.perturbation.epsilon})")


def compose_members(overrides: list[str], member_spec: list[str]) -> tuple[list[DictConfig], list[list[str]]]:
    """Each member's composed config (the shared overrides plus its own) and its own overrides."""
    members = member_overrides(member_spec)
    cfgs = [compose(overrides + m) for m in members]
    check_members(cfgs)
    return cfgs, members


def run_batched(cfgs: list[DictConfig], run_dirs: list[Path], overrides: list[list[str]] | None = None) -> list[dict]:
    """Train the members together; member k's directory gets the files of an ordinary run (no resume of an
    interrupted batched policy phase: it starts again; the CVAE phase resumes/reuses through the cache)."""
    inputs = RunInputs(cfgs[0])  # validates member 0; the others differ only in seed / mla / epsilon
    check_device_settings(cfgs[0], resolve_device(str(cfgs[0].device)))  # before any directory is made
    for cfg in cfgs:  # each member's CVAE (seeds differ)
        check_cache_dir(cfg, inputs)
    if cfgs[0].flush_denormals:
        flush_denormals(True)  # process-wide; see plas.utils.flush_denormals
    runs = []
    for k, (cfg, d) in enumerate(zip(cfgs, run_dirs, strict=True)):
        d = Path(d)
        (d / ".hydra").mkdir(parents=True, exist_ok=True)
        OmegaConf.save(cfg, d / ".hydra" / "config.yaml", resolve=False)
        OmegaConf.save(OmegaConf.create(overrides[k] if overrides else []), d / ".hydra" / "overrides.yaml")
        run = Run(cfg, d, inputs, group_dir=d.parent)  # the members are one group (--out)
        run.dir.create()
        run.open_tracking()
        runs.append(run)
    with console_log([r.dir.path / CONSOLE for r in runs]):  # the one process's output, in every member's dir
        try:
            return _train_members(cfgs, runs, inputs)
        except Interrupted as e:  # Ctrl-C / SIGTERM: the members not finished end `interrupted`
            for r in runs:
                if (read_summary(r.dir.path) or {}).get("status") == "running":
                    r.end_summary("interrupted", [], None, 0, e.where(), r.cvae_key)
            raise


def _train_members(cfgs: list[DictConfig], runs: list[Run], inputs: RunInputs) -> list[dict]:
    for r in runs:
        r.summary("running", [], None, 0)
    c0, device = cfgs[0], runs[0].device
    buffer = TensorBuffer.from_transitions(inputs.data, device=device, seed=int(c0.seed))
    cvaes, keys, reused, trainers, generators = {}, [], [], [], []
    evaluators = [make_evaluator(c, inputs, device) for c in cfgs]
    for r, cfg, evaluator in zip(runs, cfgs, evaluators, strict=True):
        seed = int(cfg.seed)
        set_seed(seed)  # what a separate run's execute() does before its CVAE phase
        buffer.generator.manual_seed(seed)
        cvae, was_reused, key = r.cvae_phase(buffer)
        cvae = cvaes.setdefault(key, cvae)  # members with the same CVAE key share one decoder in memory
        r.evaluate_baseline(cvae, key, evaluator)
        keys.append(key)
        reused.append(was_reused)
        set_seed(seed + 1)
        trainers.append(FastPolicyTrainer(cvae, inputs.data.obs_dim, inputs.data.action_dim, cfg.policy,
                                          cfg.perturbation))
        generators.append(torch.Generator(device=device).manual_seed(seed + 1))
    batched = BatchedPolicyTrainer(trainers)
    steps, batch_size = int(c0.policy.steps), int(c0.policy.batch_size)
    evals: list[list[dict]] = [[] for _ in runs]
    status, errors, done = ["running"] * len(runs), [None] * len(runs), [0] * len(runs)
    print(f"[plas] batched policy phase: {len(runs)} members, {steps} steps, "
          f"{'one shared' if batched.shared_decoder else 'stacked'} decoder", flush=True)

    def on_log(step: int, metrics: dict[str, torch.Tensor]) -> str:
        table = torch.stack(list(metrics.values())).tolist()  # (metrics, K): one host sync for all members
        for k, run in enumerate(runs):
            if status[k] != "running":
                continue
            values = {key: row[k] for key, row in zip(metrics, table, strict=True)}
            try:
                check_finite("policy", step, values)
                check_tensors("policy", step, batched.member_tensors(k), {key: v[k] for key, v in metrics.items()})
            except Diverged as e:  # this member stops counting; the others go on
                status[k], errors[k] = "diverged", str(e)
                print(f"[plas] member {k}: {e}", flush=True)
                continue
            run.dir.log({"phase": "policy", "step": step, **values})
            run.tracking.log_train("policy", step, values)
        return f"members running={status.count('running')}"

    def on_step(step: int) -> str | None:
        if step % int(c0.eval.every) != 0 and step != steps:
            return None
        for k, (run, evaluator) in enumerate(zip(runs, evaluators, strict=True)):
            if status[k] != "running":
                continue
            done[k] = step
            if evaluator is not None:
                evals[k].append(evaluation_row(step, evaluator(trainers[k].policy), inputs, run.start))
                run.dir.write_evals(evals[k])
                run.tracking.log_eval(step, evals[k][-1])
        return f"evaluated at {step}"

    update = step_function(lambda: batched.update(buffer.sample_members(generators, batch_size)), c0, "policy",
                           device, generators)
    train_loop("policy", update, steps=steps, start_step=0, log_every=int(c0.log.every),
               checkpoint_every=int(c0.checkpoint.every), on_log=on_log, on_step=on_step)
    batched.sync_optimizers()
    summaries = []
    for k, run in enumerate(runs):
        if status[k] == "running":
            run.dir.save_checkpoint(own_storage(policy_checkpoint(trainers[k], steps, evals[k], generators[k],
                                                                  run.identity)))
            run.dir.save_final_policy(own_storage(trainers[k].policy.state_dict()))
            run.write_policy(trainers[k].policy, evals[k])
            done[k], status[k] = steps, "completed"
        summaries.append(run.summary(status[k], evals[k], reused[k], done[k], errors[k], keys[k]))
    for evaluator in evaluators:
        if evaluator is not None:
            evaluator.close()
    return summaries
