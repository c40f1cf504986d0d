"""The training sections: `train` (steps/s of every candidate, round-robin), `bounds` (where a step's time
goes), `denormals` (subnormals flushed or not, along a run), `long` (this project against d3rlpy, along a
run)."""

from __future__ import annotations

import statistics

import torch
import torch.nn.functional as F

from plas.bench.trainers import cvae_trainer, plain_loop, policy_trainer, tiny_trainers
from plas.data.batch import TensorBuffer
from plas.train.speed import CLOCK, round_robin, timed
from plas.utils import flush_denormals

PERTURBATION_EPSILON = 0.05  # the policy+perturbation candidate (the perturbation group's eps0.05)


def _steps(update, buffer: TensorBuffer, args):
    """run(n) -> steps/s of n updates on fresh batches, on the benchmark's clock."""
    clock = CLOCK[args.clock]
    return lambda n: timed(update, buffer, args.batch_size, n, clock)


# ---- train -------------------------------------------------------------------------------------------------
def bench_train(args, device, buffer, d3) -> list[tuple[str, str, float, list[float]]]:
    """(phase, candidate, median steps/s, per-repeat rates) of this project's trainers (fast fp32 and bf16,
    the readable reference), the plain loop and d3rlpy (when `d3` is a driver)."""
    cvae_fast, pol_fast = cvae_trainer(device), policy_trainer(device)
    cvae_bf16, pol_bf16 = cvae_trainer(device, precision="bf16"), policy_trainer(device, precision="bf16")
    cvae_ref, pol_ref = cvae_trainer(device, impl="reference"), policy_trainer(device, impl="reference")
    pert_fast = policy_trainer(device, epsilon=PERTURBATION_EPSILON)
    plain_cvae = plain_loop(cvae_trainer(device, impl="reference"))
    plain_policy = plain_loop(policy_trainer(device, impl="reference"))

    cands = {
        ("cvae", "plas fp32"): _steps(cvae_fast.update, buffer, args),
        ("cvae", "plas bf16 (opt-in)"): _steps(cvae_bf16.update, buffer, args),
        ("cvae", "plas fp32 impl=reference"): _steps(cvae_ref.update, buffer, args),
        ("cvae", "plain loop"): _steps(plain_cvae.update, buffer, args),
        ("policy", "plas fp32"): _steps(pol_fast.update, buffer, args),
        ("policy", "plas bf16 (opt-in)"): _steps(pol_bf16.update, buffer, args),
        ("policy", "plas fp32 impl=reference"): _steps(pol_ref.update, buffer, args),
        ("policy", "plain loop"): _steps(plain_policy.update, buffer, args),
        ("policy+perturbation", "plas fp32"): _steps(pert_fast.update, buffer, args),
    }
    if d3 is not None:
        cands[("cvae", "d3rlpy 2.8.1 PLAS")] = d3.runner("cvae")
        cands[("policy", "d3rlpy 2.8.1 PLAS")] = d3.runner("policy")
        cands[("policy+perturbation", "d3rlpy 2.8.1 PLASWithPerturbation")] = d3.runner("policy_perturbation")
    rates = round_robin(cands, args.steps, args.repeats)
    return [(phase, name, statistics.median(r), r) for (phase, name), r in rates.items()]


def print_train(args, rows) -> None:
    print(f"\n== training: gradient steps/s, median of {args.repeats} x {args.steps} steps (round-robin)")
    print("ratios: median over repeats of the per-repeat ratio "
          "(a repeat measures all candidates back to back)")
    print(f"{'phase':<22}{'candidate':<36}{'steps/s':>9}{'vs plain':>10}{'vs d3rlpy':>11}")
    ref = {(ph, nm): rs for ph, nm, _, rs in rows}

    def ratio(rs, other):
        return statistics.median(a / b for a, b in zip(rs, other, strict=True)) if other else float("nan")

    for phase, name, rate, rs in rows:
        plain = ref.get((phase, "plain loop"))
        d3r = next((r for (ph, nm), r in ref.items() if ph == phase and nm.startswith("d3rlpy")), None)
        print(f"{phase:<22}{name:<36}{rate:>9.1f}{ratio(rs, plain):>10.2f}{ratio(rs, d3r):>11.2f}")


# ---- bounds ------------------------------------------------------------------------------------------------
_PRODUCTS = {torch.mm, torch.addmm, torch.bmm, torch.baddbmm, torch.matmul, F.linear}
_OPTIMISER = {torch._fused_adam_, torch._foreach_add_, torch._foreach_lerp_, torch._foreach_copy_}
_METADATA = {"__get__", "dim", "numel", "size", "_set_grad_enabled"}  # attribute reads, not kernels


class _Recorder(torch.overrides.TorchFunctionMode):
    """Records every torch call one training step makes, with its real arguments, sorted into matrix products,
    optimiser kernels and other kernels (elementwise, reductions, concatenations, views, sampling), so that
    `bench_bounds` can replay each kind alone."""

    def __init__(self):
        super().__init__()
        self.calls: dict[str, list] = {"products": [], "optimiser": [], "other": []}

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        kind = "products" if func in _PRODUCTS else "optimiser" if func in _OPTIMISER else "other"
        if kind != "other" or getattr(func, "__name__", "") not in _METADATA:
            self.calls[kind].append((func, args, kwargs))
        return func(*args, **kwargs)


def _replay(calls, device, clock):
    def run(n: int) -> float:
        start = clock()
        for _ in range(n):
            for func, a, kw in calls:
                func(*a, **kw)
        if device.type == "cuda":
            torch.cuda.synchronize()
        return n / (clock() - start)
    return run


def bench_bounds(args, device, buffer) -> list[dict]:
    """Where a step's time goes: the full step against replays of only its matrix products, only its
    optimiser kernels (Adam, Polyak averaging, bf16 weight copies) and only its other torch calls, with the
    same tensors, shapes and layouts as in the step (recorded from one real step). What is left is the step's
    own Python. 1000 / (products + optimiser) is a rate no rewrite of the rest can beat; 1000 / (all three)
    is the rate of these same kernels with no Python at all."""
    bs, rows, clock = args.batch_size, [], CLOCK[args.clock]
    for precision in ("fp32", "bf16"):
        full = {"cvae": cvae_trainer(device, precision=precision),
                "policy": policy_trainer(device, precision=precision)}
        tiny = dict(zip(("cvae", "policy"), tiny_trainers(device, precision), strict=True))
        for phase, trainer in full.items():
            for _ in range(20):
                trainer.update(buffer.sample(bs))
                tiny[phase].update(buffer.sample(bs))
            rec = _Recorder()
            with rec:
                trainer.update(buffer.sample(bs))
            products, optimiser, other = rec.calls["products"], rec.calls["optimiser"], rec.calls["other"]
            rates = round_robin({"step": _steps(trainer.update, buffer, args),
                                 "products": _replay(products, device, clock),
                                 "optimiser": _replay(optimiser, device, clock),
                                 "other": _replay(other, device, clock),
                                 "tiny": _steps(tiny[phase].update, buffer, args)},
                                args.steps, args.repeats)
            ms = {k: 1000.0 / statistics.median(v) for k, v in rates.items()}
            kernels = ms["products"] + ms["optimiser"] + ms["other"]
            rows.append({"phase": phase, "precision": precision, "n_products": len(products),
                         "n_other": len(other), "step_ms": ms["step"], "products_ms": ms["products"],
                         "optimiser_ms": ms["optimiser"], "other_ms": ms["other"],
                         "python_ms": ms["step"] - kernels, "tiny_step_ms": ms["tiny"],
                         "bound_steps_per_s": 1000.0 / (ms["products"] + ms["optimiser"]),
                         "kernels_steps_per_s": 1000.0 / kernels, "steps_per_s": 1000.0 / ms["step"]})
    return rows


def print_bounds(args, rows) -> None:
    print(f"\n== where a step's time goes: ms per step, median of {args.repeats} x {args.steps} "
          "(replays of the step's own products / optimiser kernels)")
    print(f"{'phase':<8}{'precision':<11}{'step':>7}{'products':>10}{'optimiser':>11}{'other':>7}"
          f"{'python':>8}{'8-unit':>8}{'steps/s':>9}{'kernels':>9}{'bound':>8}")
    for r in rows:
        print(f"{r['phase']:<8}{r['precision']:<11}{r['step_ms']:>7.2f}{r['products_ms']:>10.2f}"
              f"{r['optimiser_ms']:>11.2f}{r['other_ms']:>7.2f}{r['python_ms']:>8.2f}"
              f"{r['tiny_step_ms']:>8.2f}{r['steps_per_s']:>9.1f}{r['kernels_steps_per_s']:>9.1f}"
              f"{r['bound_steps_per_s']:>8.1f}")
    print("other: every other torch call of the step (elementwise, reductions, cat, views, sampling), "
          "replayed; python = step - the three; 8-unit: the same step with 8-unit networks "
          "(Python and dispatch)")
    print("kernels = 1000 / (products + optimiser + other): these kernels with no Python; "
          "bound = 1000 / (products + optimiser)")


# ---- along a run: denormals, long --------------------------------------------------------------------------
def alternating(runs: dict, total: int, chunk: int, stretch: int = 1000) -> dict[str, list[float]]:
    """runs: name -> run(n_steps) returning steps/s. Chunks of `chunk` steps of each candidate in turn (so all
    see the same machine), `total` steps each, from their first step; steps/s per `stretch` steps."""
    chunk = min(chunk, total)
    per = max(1, min(stretch, total) // chunk)  # chunks per reported stretch
    elapsed: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(total // chunk):
        for name, run in runs.items():
            elapsed[name].append(chunk / run(chunk))
    return {name: [per * chunk / sum(ts[i:i + per]) for i in range(0, len(ts) - per + 1, per)]
            for name, ts in elapsed.items()}


def _phase_trainer(device, phase: str):
    return cvae_trainer(device, seed=0) if phase == "cvae" else policy_trainer(device, seed=0)


def bench_denormals(args, device, buffer) -> dict:
    """Two identical trainers per phase, one with subnormals flushed (FTZ/DAZ) and one without, trained in
    alternating chunks of 250 steps (so both see the same machine), each from its first step, for
    --denormal-steps steps: steps/s per stretch of 1,000 steps. Subnormals appear in Adam's moment estimates
    after several hundred steps and accumulate, so the gap grows along a run."""
    def run_with(trainer, flushed: bool):
        steps = _steps(trainer.update, buffer, args)

        def run(n: int) -> float:
            flush_denormals(flushed)
            return steps(n)
        return run

    out = {}
    for phase in ("cvae", "policy"):
        runs = {mode: run_with(_phase_trainer(device, phase), mode == "flushed")
                for mode in ("flushed", "not flushed")}
        out[phase] = alternating(runs, args.denormal_steps, 250)
    flush_denormals(not args.no_flush_denormals)
    return out


def bench_long(args, device, buffer, d3) -> dict:
    """Along the first --long-steps steps of each phase: this project (as configured: subnormals flushed
    unless --no-flush-denormals) against d3rlpy as shipped, in alternating chunks of 500 steps, each trainer
    from its first step; steps/s per stretch of 1,000 steps. The train section's ~1,000 steps per candidate
    end before subnormal floats build up; a real run is 500,000 steps per phase."""
    out = {}
    for phase in ("cvae", "policy"):
        runs = {"plas fp32": _steps(_phase_trainer(device, phase).update, buffer, args)}
        if d3 is not None:
            runs["d3rlpy 2.8.1"] = d3.runner(phase)
        out[phase] = alternating(runs, args.long_steps, 500)
    return out


def print_stretches(series: dict[str, dict[str, list[float]]], width: int) -> None:
    """Per phase, a row of rates per candidate, then the ratio of the first two candidates."""
    for phase, cands in series.items():
        for name, rates in cands.items():
            print(f"{phase:<8}{name:<{width}}" + "".join(f"{r:>8.1f}" for r in rates))
        if len(cands) == 2:
            first, second = cands.values()
            print(f"{phase:<8}{'ratio':<{width}}"
                  + "".join(f"{x / y:>8.2f}" for x, y in zip(first, second, strict=True)))
