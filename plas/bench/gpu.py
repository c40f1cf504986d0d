"""The gpu suite, one prepared measurement of a CUDA device in at most 8 minutes:

    python -m plas.bench --suite gpu --json gpu.json

steps/s of each phase at the paper's sizes (fp32, tf32, bf16; with and without CUDA graphs), member-steps/s of
batched policies (K = 1, 4, 12 = Figure 6's runs per dataset on their 3 CVAEs, 16, 64), the time of one
evaluation (10 full-length Hopper-v5 episodes), the projected wall time of the whole Figure 6 sweep on this
device, then the CUDA tests (`pytest -m cuda`, in a subprocess). The JSON file is rewritten after every
section, so what was measured survives a run cut short. Without CUDA the suite refuses (one line, exit 2).
"""

from __future__ import annotations

import gc
import json
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from plas.algo.fast.batched import BatchedPolicyTrainer
from plas.algo.fast.graphs import GraphedStep
from plas.bench.evaluation import ENV_ID, EPISODES, LENGTH
from plas.bench.trainers import TINY, cvae_trainer, new_cvae, paper_sizes, policy_trainer
from plas.config import CVAEConfig, PolicyConfig
from plas.data.batch import TensorBuffer
from plas.envs.evaluator import Evaluator
from plas.train.speed import STATE_DIM, synthetic_buffer

PRECISIONS = ("fp32", "tf32", "bf16")
MEMBERS = (1, 4, 12, 16, 64)
MEMBER_MODES = (("fp32", False), ("fp32", True), ("tf32", True))  # (precision, CUDA graph)
MAX_LATENT_ACTIONS = (0.5, 1.0, 2.0, 3.0)
BATCH = 100
# Figure 6: 12 datasets x 4 max latent actions x 3 seeds = 144 runs of 5e5 + 5e5 steps; one CVAE per (dataset,
# seed) = 36; an evaluation (10 episodes) every 5000 policy steps; plas-batched groups a dataset's 12 runs.
FIGURE6 = {"runs": 144, "cvaes": 36, "cvae_steps": 500_000, "policy_steps": 500_000, "eval_every": 5000,
           "members_per_process": 12}
BUDGET_S = 470.0  # the whole suite, tests included: under 8 minutes
MEASURE_S = 200.0  # the measurements stop starting new rows after this; the tests get the rest


class Clock:
    """Seconds since the suite started, against its two deadlines."""

    def __init__(self, budget: float, measure: float):
        self.start, self.budget, self.measure = time.perf_counter(), budget, measure

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def measuring_over(self) -> bool:
        return self.elapsed() > self.measure


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def rate(step, device: torch.device, seconds: float, min_steps: int) -> tuple[float, int]:
    """(steps/s, steps timed) of step(): at least `min_steps` steps, more until a timing lasts `seconds`."""
    n = min_steps
    while True:
        _sync(device)
        t0 = time.perf_counter()
        for _ in range(n):
            step()
        _sync(device)
        el = time.perf_counter() - t0
        if el >= seconds:
            return n / el, n
        n = max(2 * n, int(1.2 * n * seconds / max(el, 1e-6)))


def _measure(row: dict, make_step, device, timing: dict, clock: Clock) -> dict:
    """Fill row with steps/s of the step make_step() builds (or why not); the builder's memory is freed."""
    if clock.measuring_over():
        return row | {"skipped": "time budget"}
    try:
        step = make_step()
        for _ in range(timing["warmup"]):  # includes a graph's eager warm-up and its capture
            step()
        r, n = rate(step, device, timing["seconds"], timing["min_steps"])
        row |= {"steps_per_s": r, "ms_per_step": 1000.0 / r, "steps_timed": n}
    except Exception as e:  # one failing mode must not cost the other rows (a GPU lease is short)
        row |= {"error": f"{type(e).__name__}: {e}"[:400]}
    finally:
        step = None
        gc.collect()
        if device.type == "cuda":
            torch.cuda.empty_cache()
    return row


def _own_buffer(buffer: TensorBuffer, seed: int = 0) -> TensorBuffer:
    """The same table with a generator of its own (each graph registers its own)."""
    return TensorBuffer(buffer.table, buffer.obs_dim, buffer.action_dim, seed)


def _graphed(step, gens, graph: bool):
    return GraphedStep(step, gens) if graph else step


def _phase_label(r: dict) -> str:
    return f"{r['phase']} {r['precision']} graph={'on' if r['cuda_graph'] else 'off'}"


def _members_label(r: dict) -> str:
    return f"K={r['members']} ({r['cvaes']} CVAE) {r['precision']} graph={'on' if r['cuda_graph'] else 'off'}"


class _Rows(list):
    """Rows that print themselves as they come (a log cut short still shows them)."""

    def __init__(self, label):
        super().__init__()
        self.label = label

    def append(self, row: dict) -> None:
        super().append(row)
        print(_line(row, self.label(row)), flush=True)


def bench_phases(device, buffer, sizes: dict, timing: dict, clock: Clock) -> list[dict]:
    """Steps/s of a single run's CVAE and policy steps in every precision, with and without a CUDA graph."""
    rows = _Rows(_phase_label)
    for phase in ("cvae", "policy"):
        for precision in PRECISIONS:
            for graph in (False, True):
                row = {"phase": phase, "precision": precision, "cuda_graph": graph}
                if graph and device.type != "cuda":
                    rows.append(row | {"skipped": "CUDA graphs need CUDA"})
                    continue

                def make(phase=phase, precision=precision, graph=graph):
                    buf = _own_buffer(buffer)
                    if phase == "cvae":
                        t = cvae_trainer(device, precision=precision, hidden=sizes["cvae"])
                    else:
                        cvae = new_cvae(device, CVAEConfig(hidden=sizes["cvae"]))
                        t = policy_trainer(device, cvae, precision=precision, hidden=sizes["policy"])
                    return _graphed(lambda: t.update(buf.sample(BATCH)), [buf.generator], graph)
                rows.append(_measure(row, make, device, timing, clock))
    return list(rows)


def bench_members(device, buffer, sizes: dict, timing: dict, clock: Clock) -> list[dict]:
    """Member-steps/s of K policies trained as one batched model (plas-batched): one shared CVAE, except
    K = 12, Figure 6's runs of one dataset (4 max latent actions x 3 seeds: 3 CVAEs, stacked decoders)."""
    rows = _Rows(_members_label)
    for k in MEMBERS:
        n_cvaes = 3 if k == FIGURE6["members_per_process"] else 1
        for precision, graph in MEMBER_MODES:
            row = {"members": k, "precision": precision, "cuda_graph": graph, "cvaes": n_cvaes}
            if graph and device.type != "cuda":
                rows.append(row | {"skipped": "CUDA graphs need CUDA"})
                continue

            def make(k=k, n_cvaes=n_cvaes, precision=precision, graph=graph):
                torch.manual_seed(0)
                cvaes = [new_cvae(device, CVAEConfig(hidden=sizes["cvae"])) for _ in range(n_cvaes)]
                per_cvae = -(-k // n_cvaes)
                members = [policy_trainer(device, cvaes[i // per_cvae], precision=precision,
                                          hidden=sizes["policy"],
                                          max_latent_action=MAX_LATENT_ACTIONS[i % len(MAX_LATENT_ACTIONS)])
                           for i in range(k)]
                batched = BatchedPolicyTrainer(members)
                gens = [torch.Generator(device=device).manual_seed(i) for i in range(k)]
                return _graphed(lambda: batched.update(buffer.sample_members(gens, BATCH)), gens, graph)
            row = _measure(row, make, device, timing, clock)
            if "steps_per_s" in row:
                row["member_steps_per_s"] = k * row["steps_per_s"]
            rows.append(row)
    return list(rows)


def _env(length: int) -> gym.Env:
    # termination off, so every episode runs the full length: the evaluation's worst case
    return gym.make(ENV_ID, terminate_when_unhealthy=False, max_episode_steps=length)


def bench_evaluation(device, sizes: dict, episodes: int, length: int, repeats: int) -> dict:
    """Seconds of one evaluation (the lockstep Evaluator: one batched policy call per env step), and the part
    of it that is the policy's calls (the same number of calls on the same batch size, without the envs)."""
    torch.manual_seed(0)
    cvae = new_cvae(device, CVAEConfig(hidden=sizes["cvae"]))
    policy = policy_trainer(device, cvae, hidden=sizes["policy"]).policy
    evaluator = Evaluator(ENV_ID, episodes, 0, device, length)
    evaluator.close()
    evaluator.envs = [_env(length) for _ in range(episodes)]
    times = []
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            returns = evaluator(policy)
            times.append(time.perf_counter() - t0)
            if len(returns) != episodes or not np.isfinite(returns).all():
                raise RuntimeError(f"evaluation returned {returns}")
    finally:
        evaluator.close()
    obs = np.zeros((episodes, STATE_DIM), dtype=np.float32)
    with torch.inference_mode():
        t0 = time.perf_counter()
        for _ in range(length):
            policy(torch.as_tensor(obs, device=device)).cpu().numpy()
        calls = time.perf_counter() - t0
    seconds = statistics.median(times)
    return {"env_id": ENV_ID, "episodes": episodes, "steps_per_episode": length, "seconds": seconds,
            "times": times, "policy_calls_seconds": calls, "policy_share": calls / seconds}


# ---- the Figure 6 projection -------------------------------------------------------------------------------
def project_figure6(cvae_steps_per_s: float, member_steps_per_s: float, eval_seconds: float | None,
                    f: dict = FIGURE6) -> dict:
    """Hours of the whole Figure 6 sweep on one device: the 36 CVAE phases one after another at a single run's
    rate, the 144 policy phases at the batched member-steps/s, and (when measured) the evaluations one after
    another at the measured time of one (full-length episodes: an upper bound)."""
    cvae_h = f["cvaes"] * f["cvae_steps"] / cvae_steps_per_s / 3600
    policy_h = f["runs"] * f["policy_steps"] / member_steps_per_s / 3600
    evaluations = f["runs"] * (f["policy_steps"] // f["eval_every"])
    eval_h = None if eval_seconds is None else evaluations * eval_seconds / 3600
    return {"cvae_hours": cvae_h, "policy_hours": policy_h, "evaluations": evaluations, "eval_hours": eval_h,
            "training_hours": cvae_h + policy_h, "total_hours": cvae_h + policy_h + (eval_h or 0.0),
            # the goal: every run's 1e6 steps as member-steps within one hour
            # (144 x 1e6 / 3600 = 40,000)
            "member_steps_per_s_for_one_hour": f["runs"] * (f["cvae_steps"] + f["policy_steps"]) / 3600}


def _pick(rows: list[dict], value: str, **match) -> float | None:
    vals = [r[value] for r in rows if value in r and all(r.get(k) == v for k, v in match.items())]
    return max(vals) if vals else None


def projections(phases: list[dict], members: list[dict], evaluation: dict | None) -> dict:
    """The projection at the defaults on CUDA (fp32, CUDA graphs on; uncaptured where graphs were not
    measured) and at the fastest mode measured (tf32 / bf16 change results: they are other settings, not
    free speed)."""
    k = FIGURE6["members_per_process"]
    eval_s = evaluation.get("seconds") if evaluation else None
    out = {}
    for graph in (True, False):
        cvae = _pick(phases, "steps_per_s", phase="cvae", precision="fp32", cuda_graph=graph)
        mem = _pick(members, "member_steps_per_s", members=k, precision="fp32", cuda_graph=graph)
        if cvae and mem:
            out["defaults"] = project_figure6(cvae, mem, eval_s) | {"cvae_steps_per_s": cvae,
                                                                     "member_steps_per_s": mem,
                                                                     "cuda_graph": graph}
            break
    cvae, mem = _pick(phases, "steps_per_s", phase="cvae"), _pick(members, "member_steps_per_s", members=k)
    if cvae and mem:
        out["fastest"] = project_figure6(cvae, mem, eval_s) | {"cvae_steps_per_s": cvae,
                                                               "member_steps_per_s": mem}
    out["policy_hours_if_grouped_by"] = {
        str(r["members"]): FIGURE6["runs"] * FIGURE6["policy_steps"] / r["member_steps_per_s"] / 3600
        for r in members if "member_steps_per_s" in r and r["precision"] == "fp32"
        and r["cuda_graph"] == (out.get("defaults", {}).get("cuda_graph", False))}
    return out


# ---- the CUDA tests ----------------------------------------------------------------------------------------
def parse_counts(output: str) -> dict[str, int]:
    """pytest's closing line ("3 passed, 1 skipped in 4.2s") as counts."""
    lines = [line for line in output.strip().splitlines()
             if re.search(r"\d+ (passed|failed|skipped|error)", line)]
    if not lines:
        return {}
    return {word.rstrip("s") if word.startswith(("error", "warning")) else word: int(n)
            for n, word in re.findall(r"(\d+) (passed|failed|skipped|errors?|"
                                      r"deselected|xfailed|xpassed|warnings?)",
                                      lines[-1])}


def run_cuda_tests(timeout_s: float) -> dict:
    """`pytest -m cuda tests/test_cuda.py` of this checkout, in a subprocess (a fresh CUDA context)."""
    repo = Path(__file__).resolve().parents[2]
    tests = repo / "tests" / "test_cuda.py"
    if not tests.is_file():
        return {"skipped": f"{tests} not found (run the suite from a source checkout)"}
    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "cuda", "tests/test_cuda.py"]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=repo, capture_output=True, text=True, timeout=max(timeout_s, 1.0))
    except subprocess.TimeoutExpired as e:
        out = (e.stdout or b"").decode(errors="replace") if isinstance(e.stdout, bytes) else (e.stdout or "")
        return {"command": " ".join(cmd[2:]), "timed_out": True, "seconds": time.perf_counter() - t0,
                "counts": parse_counts(out), "output_tail": out[-4000:]}
    return {"command": " ".join(cmd[2:]), "returncode": proc.returncode, "seconds": time.perf_counter() - t0,
            "counts": parse_counts(proc.stdout), "output_tail": (proc.stdout + proc.stderr)[-4000:]}


# ---- the suite ---------------------------------------------------------------------------------------------
def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        p = torch.cuda.get_device_properties(device)
        return f"{p.name} ({p.total_memory / 2**30:.0f} GiB), CUDA {torch.version.cuda}"
    return "cpu"


def _line(row: dict, label: str) -> str:
    if "steps_per_s" in row:
        extra = f"{row['member_steps_per_s']:>12.0f} member-steps/s" if "member_steps_per_s" in row else ""
        return f"{label:<34}{row['steps_per_s']:>10.0f} steps/s {row['ms_per_step']:>8.3f} ms{extra}"
    return f"{label:<34}{row.get('skipped') or row.get('error')}"


def print_projection(proj: dict) -> None:
    for name, p in ((n, proj[n]) for n in ("defaults", "fastest") if n in proj):
        ev = "not measured" if p["eval_hours"] is None else f"{p['eval_hours']:.2f} h"
        print(f"Figure 6 ({name}): CVAE phases {p['cvae_hours']:.2f} h "
              f"(36 x 5e5 at {p['cvae_steps_per_s']:.0f} steps/s) + policy phases {p['policy_hours']:.2f} h "
              f"(144 x 5e5 at {p['member_steps_per_s']:.0f} member-steps/s) = {p['training_hours']:.2f} h "
              f"of training; evaluations ({p['evaluations']}, one after another) {ev}; "
              f"total {p['total_hours']:.2f} h")
    if "defaults" in proj:
        print("(one hour for the whole sweep needs "
              f"{proj['defaults']['member_steps_per_s_for_one_hour']:.0f} member-steps/s over both phases)")


def run_suite(args) -> dict:
    device = torch.device(args.device)
    tiny = bool(args.tiny)
    clock = Clock(args.budget_s, min(MEASURE_S, args.budget_s) if not tiny else args.budget_s)
    sizes = ({"cvae": TINY, "policy": TINY} if tiny else
             {"cvae": list(CVAEConfig().hidden), "policy": list(PolicyConfig().hidden)})
    timing = ({"warmup": 5, "seconds": 0.0, "min_steps": 2} if tiny else
              {"warmup": 20, "seconds": 1.0, "min_steps": 200})
    res: dict = {"suite": "gpu", "device": device_name(device), "torch": torch.__version__, "tiny": tiny,
                 "sizes": paper_sizes() if not tiny else f"tiny {TINY}", "batch": BATCH,
                 "budget_s": args.budget_s}

    def save() -> None:
        res["wall_seconds"] = clock.elapsed()
        if args.json:
            Path(args.json).write_text(json.dumps(res, indent=1))

    print(f"== gpu suite: {res['device']}, torch {torch.__version__}, {res['sizes']}, batch {BATCH}",
          flush=True)
    buffer = synthetic_buffer(device)
    print(f"\n== one run's steps/s ({res['sizes']})", flush=True)
    res["phases"] = bench_phases(device, buffer, sizes, timing, clock)
    save()
    print("\n== batched policies (plas-batched): K members in one process", flush=True)
    res["members"] = bench_members(device, buffer, sizes, timing, clock)
    save()
    episodes, length = (2, 10) if tiny else (EPISODES, LENGTH)
    try:
        res["eval"] = bench_evaluation(device, sizes, episodes, length, 1 if tiny else 2)
        e = res["eval"]
        print(f"\n== evaluation: {episodes} episodes x {length} steps of {ENV_ID}: {e['seconds']:.2f} s "
              f"(policy calls {e['policy_calls_seconds']:.2f} s of it)")
    except Exception as e:  # e.g. no MuJoCo on the GPU machine: the rest still counts
        res["eval"] = {"error": f"{type(e).__name__}: {e}"[:400]}
        print(f"\n== evaluation: {res['eval']['error']}")
    res["projection"] = projections(res["phases"], res["members"], res["eval"])
    print()
    print_projection(res["projection"])
    save()
    if tiny:
        res["cuda_tests"] = {"skipped": "--tiny"}
    else:
        gc.collect()
        if device.type == "cuda":
            torch.cuda.empty_cache()
        left = args.budget_s - clock.elapsed()
        print(f"\n== CUDA tests (pytest -m cuda, {left:.0f} s left)", flush=True)
        res["cuda_tests"] = run_cuda_tests(left)
        t = res["cuda_tests"]
        print(t.get("skipped")
              or f"{t['counts']} in {t['seconds']:.0f} s" + (" (timed out)" if t.get("timed_out") else ""))
    save()
    print(f"\nsuite done in {clock.elapsed():.0f} s" + (f"; results in {args.json}" if args.json else ""))
    return res
