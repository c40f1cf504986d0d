"""Benchmark: PLAS training, batched training, evaluation and data loading at the paper's sizes, this project
side by side with d3rlpy 2.8.1 and a plain loop in the original code's style, as ratios from one run.

    python -m plas.bench [--steps 200] [--repeats 5] [--threads N] [--d3rlpy-python PATH | --no-d3rlpy]
                         [--sections train,bounds,denormals,batched,eval,load]

Training rates are gradient steps/s on synthetic Hopper-sized data (11-dim states, 3-dim actions, batch 100,
CVAE (750, 750), actor/critic (400, 300)), medians over repeats. The candidates are measured round-robin
(repeat r of every candidate before repeat r + 1 of any), d3rlpy in a subprocess of its own virtual
environment that waits for each of its turns, so a busy shared machine slows them all alike.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from plas.algorithm import CVAE, Batch, CVAETrainer, PolicyTrainer, cvae_loss

from plas.data import TensorBuffer
from plas.utils import flush_denormals

STATE_DIM, ACTION_DIM, N = 11, 3, 200_000
D3RLPY_VENV = Path(os.environ.get("PLAS_D3RLPY_VENV", "/work/d3rlpy-venv"))


def synthetic_buffer(device: torch.device, seed: int = 0) -> TensorBuffer:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(N, STATE_DIM, generator=g)
    act = torch.rand(N, ACTION_DIM, generator=g) * 2 - 1
    return TensorBuffer.from_arrays(obs, act, torch.randn(N, generator=g), torch.randn(N, STATE_DIM, generator=g),
                                    torch.zeros(N), device=device, seed=seed)


class PlainCVAE:
    """The original code's CVAE step: plain Adam, no fused kernels."""

    def __init__(self, cvae: CVAE):
        self.cvae = cvae
        self.optim = torch.optim.Adam(cvae.parameters(), lr=1e-4)

    def update(self, b: Batch):
        recon, mean, std = self.cvae(b.state, b.action)
        loss = cvae_loss(recon, b.action, mean, std, 0.5)[0]
        self.optim.zero_grad()
        loss.backward()
        self.optim.step()
        return loss


class PlainPolicy:
    """The original code's policy step: plain Adam, full backward (critic grads too), loop Polyak update."""

    def __init__(self, t: PolicyTrainer):
        self.t = t
        self.actor_optim = torch.optim.Adam(t.policy.parameters(), lr=1e-4)
        self.critic_optim = torch.optim.Adam(t.critic.parameters(), lr=1e-3)

    def update(self, b: Batch):
        t = self.t
        with torch.no_grad():
            tq1, tq2 = t.critic_target(b.next_state, t.policy_target(b.next_state))
            y = b.reward + b.not_done * 0.99 * torch.min(tq1, tq2)
        q1, q2 = t.critic(b.state, b.action)
        critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.critic_optim.zero_grad()
        critic_loss.backward()
        self.critic_optim.step()
        actor_loss = -t.critic.q1_value(b.state, t.policy(b.state)).mean()
        self.actor_optim.zero_grad()
        actor_loss.backward()
        self.actor_optim.step()
        for net, tgt in ((t.critic, t.critic_target), (t.policy, t.policy_target)):
            for p, tp in zip(net.parameters(), tgt.parameters(), strict=True):
                tp.data.copy_(0.005 * p.data + 0.995 * tp.data)
        return critic_loss


def steps_per_second(update, buffer: TensorBuffer, batch_size: int, steps: int, repeats: int) -> float:
    """Median rate of one candidate on its own (kept for callers of the core benchmark)."""
    rates = round_robin({"x": lambda n: _timed(update, buffer, batch_size, n)}, steps, repeats)["x"]
    return statistics.median(rates)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


# Wall-clock time by default. `--clock cpu` (with --threads 1) times the process's CPU time instead: on a
# shared machine it leaves out the time the one thread waits for a core, so the rates measure the code.
CLOCK = {"wall": time.perf_counter, "cpu": time.process_time}
clock = CLOCK["wall"]


def _timed(update, buffer: TensorBuffer, batch_size: int, steps: int) -> float:
    start = clock()
    for _ in range(steps):
        update(buffer.sample(batch_size))
    _sync(buffer.device)
    return steps / (clock() - start)


def round_robin(candidates: dict, steps: int, repeats: int, warmup: int | None = None) -> dict[str, list[float]]:
    """candidates: name -> run(n_steps) returning steps/s. Warm-up once, then repeat r of every candidate
    before repeat r + 1 of any."""
    for run in candidates.values():
        run(warmup if warmup is not None else max(10, steps // 10))
    rates: dict[str, list[float]] = {name: [] for name in candidates}
    for _ in range(repeats):
        for name, run in candidates.items():
            rates[name].append(run(steps))
    return rates


def make_trainers(device: torch.device, epsilon: float = 0.0, precision: str = "fp32", fast: bool = True,
                  max_latent_action: float = 2.0, seed: int = 0):
    torch.manual_seed(seed)
    cvae = CVAE(STATE_DIM, ACTION_DIM, 2 * ACTION_DIM, (750, 750), 1.0).to(device)
    cvae_trainer = CVAETrainer(cvae, lr=1e-4, kl_weight=0.5, precision=precision, fast=fast)
    policy_cvae = CVAE(STATE_DIM, ACTION_DIM, 2 * ACTION_DIM, (750, 750), 1.0).to(device)
    policy_trainer = make_policy(policy_cvae, epsilon, precision, fast, max_latent_action)
    return cvae_trainer, policy_trainer


def tiny_trainers(device: torch.device, precision: str = "fp32"):
    """The same two trainers with 8-unit networks: their kernels are nearly free, so a step's time is the
    Python and dispatch cost of the step."""
    torch.manual_seed(0)
    cvae = CVAETrainer(CVAE(STATE_DIM, ACTION_DIM, 2 * ACTION_DIM, (8, 8), 1.0).to(device), lr=1e-4, kl_weight=0.5,
                       precision=precision)
    policy = make_policy(CVAE(STATE_DIM, ACTION_DIM, 2 * ACTION_DIM, (8, 8), 1.0).to(device), precision=precision,
                         hidden=(8, 8))
    return cvae, policy


def make_policy(cvae: CVAE, epsilon: float = 0.0, precision: str = "fp32", fast: bool = True,
                max_latent_action: float = 2.0, hidden=(400, 300)) -> PolicyTrainer:
    return PolicyTrainer(cvae, STATE_DIM, ACTION_DIM, hidden=hidden, perturbation_hidden=hidden,
                         max_latent_action=max_latent_action, epsilon=epsilon, actor_lr=1e-4, critic_lr=1e-3,
                         discount=0.99, tau=0.005, lmbda=1.0, precision=precision, fast=fast)


# ---- d3rlpy, in its own virtual environment ----------------------------------------------------------------
# The driver is sent to the other interpreter as source text: it builds d3rlpy's PLAS / PLASWithPerturbation
# at the paper's sizes on synthetic data of the same shape, then serves "run PHASE N" requests on stdin so its
# repeats interleave with ours. It times `algo.update(batch)` on pre-sampled batches (d3rlpy's own
# per-transition sampling is left out, which favours d3rlpy).
D3RLPY_DRIVER = r'''
import json, sys, time
import numpy as np, torch, d3rlpy
from d3rlpy.algos import PLASConfig, PLASWithPerturbationConfig
from d3rlpy.models.encoders import VectorEncoderFactory
from d3rlpy.dataset import MDPDataset
a = json.loads(sys.argv[1])
if a["flush_denormals"]:
    torch.set_flush_denormal(True)  # before torch's thread pool exists, so its threads inherit the mode
torch.set_num_threads(a["threads"])
clock = time.process_time if a["clock"] == "cpu" else time.perf_counter
d3rlpy.seed(0)
rng = np.random.default_rng(0)
n, sd, ad = a["n"], a["state_dim"], a["action_dim"]
timeouts = np.zeros(n, dtype=np.float32); timeouts[999::1000] = 1.0
ds = MDPDataset(rng.standard_normal((n, sd)).astype(np.float32), (rng.random((n, ad)) * 2 - 1).astype(np.float32),
                rng.standard_normal(n).astype(np.float32), np.zeros(n, dtype=np.float32), timeouts=timeouts)
algos = {}
for name, cls, warmup in (("cvae", PLASConfig, 10**9), ("policy", PLASConfig, 0),
                          ("policy_perturbation", PLASWithPerturbationConfig, 0)):
    algo = cls(batch_size=a["batch_size"], warmup_steps=warmup,
               actor_encoder_factory=VectorEncoderFactory(a["hidden"]),
               critic_encoder_factory=VectorEncoderFactory(a["hidden"]),
               imitator_encoder_factory=VectorEncoderFactory(a["cvae_hidden"])).create(device="cpu:0")
    algo.build_with_dataset(ds)
    algos[name] = (algo, [ds.sample_transition_batch(a["batch_size"]) for _ in range(a["n_batches"])])
print("D3RLPY " + json.dumps({"ready": True, "d3rlpy": d3rlpy.__version__, "torch": torch.__version__,
                  "threads": torch.get_num_threads()}), flush=True)
for line in sys.stdin:
    cmd, name, steps = line.split()
    algo, batches = algos[name]
    t = clock()
    for i in range(int(steps)):
        algo.update(batches[i % len(batches)])
    print("D3RLPY " + json.dumps({"rate": int(steps) / (clock() - t)}), flush=True)
'''


def ensure_d3rlpy(python: str | None) -> str:
    """The interpreter of d3rlpy's own venv; created (torch 2.13.0 CPU first, then d3rlpy 2.8.1) if missing."""
    if python:
        return python
    exe = D3RLPY_VENV / "bin" / "python"
    if not exe.is_file():
        print(f"[bench] creating d3rlpy's virtual environment in {D3RLPY_VENV}", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(D3RLPY_VENV)], check=True)
        pip = [str(exe), "-m", "pip", "install", "-q"]
        subprocess.run(pip + ["torch==2.13.0"], check=True)  # first, so no CUDA build is pulled
        subprocess.run(pip + ["d3rlpy==2.8.1"], check=True)
    return str(exe)


class D3rlpy:
    def __init__(self, python: str, threads: int, batch_size: int, clock_name: str = "wall",
                 flush_denormals: bool = False, n_batches: int = 64):
        args = {"threads": threads, "clock": clock_name, "flush_denormals": flush_denormals, "n_batches": n_batches,
                "n": N, "state_dim": STATE_DIM, "action_dim": ACTION_DIM,
                "batch_size": batch_size, "hidden": [400, 300], "cvae_hidden": [750, 750]}
        self.proc = subprocess.Popen([python, "-c", D3RLPY_DRIVER, json.dumps(args)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self.info = self._read()

    def _read(self) -> dict:
        while True:  # d3rlpy logs to stdout too: our replies carry a prefix
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError("the d3rlpy driver exited early (run it by hand to see why)")
            if line.startswith("D3RLPY "):
                return json.loads(line[len("D3RLPY "):])

    def runner(self, phase: str):
        def run(steps: int) -> float:
            self.proc.stdin.write(f"run {phase} {steps}\n")
            self.proc.stdin.flush()
            return self._read()["rate"]
        return run

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)

    def __enter__(self) -> D3rlpy:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def d3rlpy_for(args, device: torch.device, n_batches: int = 64):
    """The d3rlpy driver for this benchmark run as a context (closed on exit), or a null context yielding None
    with --no-d3rlpy or off the CPU."""
    if args.no_d3rlpy or device.type != "cpu":
        return contextlib.nullcontext()
    return D3rlpy(ensure_d3rlpy(args.d3rlpy_python), torch.get_num_threads(), args.batch_size, args.clock,
                  args.d3rlpy_flush_denormals, n_batches=n_batches)


# ---- sections ------------------------------------------------------------------------------------------------
def bench_train(args, device, buffer, d3) -> list[tuple[str, str, float, list[float]]]:
    bs = args.batch_size
    cvae_fast, pol_fast = make_trainers(device)
    cvae_bf16, pol_bf16 = make_trainers(device, precision="bf16")
    _, pert_fast = make_trainers(device, epsilon=0.05)
    plain_cvae = PlainCVAE(make_trainers(device)[0].cvae)
    plain_policy = PlainPolicy(make_trainers(device)[1])

    def ours(update):
        return lambda n: _timed(update, buffer, bs, n)

    cands = {
        ("cvae", "plas fp32"): ours(cvae_fast.update),
        ("cvae", "plas bf16 (opt-in)"): ours(cvae_bf16.update),
        ("cvae", "plain loop"): ours(plain_cvae.update),
        ("policy", "plas fp32"): ours(pol_fast.update),
        ("policy", "plas bf16 (opt-in)"): ours(pol_bf16.update),
        ("policy", "plain loop"): ours(plain_policy.update),
        ("policy+perturbation", "plas fp32"): ours(pert_fast.update),
    }
    if d3 is not None:
        cands[("cvae", "d3rlpy 2.8.1 PLAS")] = d3.runner("cvae")
        cands[("policy", "d3rlpy 2.8.1 PLAS")] = d3.runner("policy")
        cands[("policy+perturbation", "d3rlpy 2.8.1 PLASWithPerturbation")] = d3.runner("policy_perturbation")
    rates = round_robin(cands, args.steps, args.repeats)
    return [(phase, name, statistics.median(r), r) for (phase, name), r in rates.items()]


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


def bench_bounds(args, device, buffer) -> list[dict]:
    """Where a step's time goes: the full step against replays of only its matrix products, only its
    optimiser kernels (Adam, Polyak averaging, bf16 weight copies) and only its other torch calls, with the
    same tensors, shapes and layouts as in the step (recorded from one real step). What is left is the step's
    own Python. 1000 / (products + optimiser) is a rate no rewrite of the rest can beat; 1000 / (all three)
    is the rate of these same kernels with no Python at all."""
    bs, rows = args.batch_size, []
    for precision in ("fp32", "bf16"):
        cvae_t, pol_t = make_trainers(device, precision=precision)
        tiny = dict(zip(("cvae", "policy"), tiny_trainers(device, precision), strict=True))
        for phase, trainer in (("cvae", cvae_t), ("policy", pol_t)):
            for _ in range(20):
                trainer.update(buffer.sample(bs))
                tiny[phase].update(buffer.sample(bs))
            rec = _Recorder()
            with rec:
                trainer.update(buffer.sample(bs))
            products, optimiser, other = rec.calls["products"], rec.calls["optimiser"], rec.calls["other"]

            def replay(calls):
                def run(n: int) -> float:
                    start = clock()
                    for _ in range(n):
                        for func, a, kw in calls:
                            func(*a, **kw)
                    _sync(device)
                    return n / (clock() - start)
                return run

            rates = round_robin({"step": lambda n, t=trainer: _timed(t.update, buffer, bs, n),
                                 "products": replay(products), "optimiser": replay(optimiser),
                                 "other": replay(other),
                                 "tiny": lambda n, t=tiny[phase]: _timed(t.update, buffer, bs, n)},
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


def alternating(runs: dict, total: int, chunk: int, stretch: int = 1000) -> dict[str, list[float]]:
    """runs: name -> run(n_steps) returning steps/s. Chunks of `chunk` steps of each candidate in turn (so all see
    the same machine), `total` steps each, from their first step; steps/s per stretch of `stretch` steps."""
    chunk = min(chunk, total)
    per = max(1, min(stretch, total) // chunk)  # chunks per reported stretch
    elapsed: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(total // chunk):
        for name, run in runs.items():
            elapsed[name].append(chunk / run(chunk))
    return {name: [per * chunk / sum(ts[i:i + per]) for i in range(0, len(ts) - per + 1, per)]
            for name, ts in elapsed.items()}


def bench_denormals(args, device, buffer) -> dict:
    """Two identical trainers per phase, one with subnormals flushed (FTZ/DAZ) and one without, trained in
    alternating chunks of 250 steps (so both see the same machine), each from its first step, for
    --denormal-steps steps: steps/s per stretch of 1,000 steps. Subnormals appear in Adam's moment estimates
    after several hundred steps and accumulate, so the gap grows along a run."""
    def run_with(trainer, flushed: bool):
        def run(n: int) -> float:
            flush_denormals(flushed)
            return _timed(trainer.update, buffer, args.batch_size, n)
        return run

    out = {}
    for phase in ("cvae", "policy"):
        runs = {mode: run_with(make_trainers(device, seed=0)[0 if phase == "cvae" else 1], mode == "flushed")
                for mode in ("flushed", "not flushed")}
        out[phase] = alternating(runs, args.denormal_steps, 250)
    flush_denormals(not args.no_flush_denormals)
    return out


def bench_long(args, device, buffer, d3) -> dict:
    """Along the first --long-steps steps of each phase: this project (as configured: subnormals flushed unless
    --no-flush-denormals) against d3rlpy as shipped, in alternating chunks of 500 steps, each trainer from its
    first step; steps/s per stretch of 1,000 steps. The train section's ~1,000 steps per candidate end before
    subnormal floats build up; a real run is 500,000 steps per phase."""
    out = {}
    for phase in ("cvae", "policy"):
        ours = make_trainers(device, seed=0)[0 if phase == "cvae" else 1]
        runs = {"plas fp32": lambda n, t=ours: _timed(t.update, buffer, args.batch_size, n)}
        if d3 is not None:
            runs["d3rlpy 2.8.1"] = d3.runner(phase)
        out[phase] = alternating(runs, args.long_steps, 500)
    return out


def _print_stretches(series: dict[str, dict[str, list[float]]], width: int) -> None:
    """Per phase, a row of rates per candidate, then the ratio of the first two candidates."""
    for phase, cands in series.items():
        for name, rates in cands.items():
            print(f"{phase:<8}{name:<{width}}" + "".join(f"{r:>8.1f}" for r in rates))
        if len(cands) == 2:
            first, second = cands.values()
            print(f"{phase:<8}{'ratio':<{width}}" + "".join(f"{x / y:>8.2f}" for x, y in zip(first, second, strict=True)))


def bench_batched(args, device, buffer) -> dict:
    """K = 4 policies (Figure 6: max latent action 0.5, 1, 2, 3) on one shared CVAE: batched vs one after
    another; the rate is summed policy steps/s (K * steps / time)."""
    from plas.batched import BatchedPolicyTrainer, sample_members

    mlas = (0.5, 1.0, 2.0, 3.0)
    k, bs = len(mlas), args.batch_size
    torch.manual_seed(0)
    cvae = CVAE(STATE_DIM, ACTION_DIM, 2 * ACTION_DIM, (750, 750), 1.0).to(device)
    seq = [make_policy(cvae, max_latent_action=m) for m in mlas]
    batched = BatchedPolicyTrainer([make_policy(cvae, max_latent_action=m) for m in mlas])
    gens = [torch.Generator(device=device).manual_seed(i) for i in range(k)]

    def sequential(n: int) -> float:
        start = clock()
        for t in seq:
            for _ in range(n):
                t.update(buffer.sample(bs))
        _sync(device)
        return k * n / (clock() - start)

    def together(n: int) -> float:
        start = clock()
        for _ in range(n):
            batched.update(sample_members(buffer, gens, bs))
        _sync(device)
        return k * n / (clock() - start)

    steps = max(20, args.steps // 2)
    rates = round_robin({"sequential": sequential, "batched": together}, steps, args.repeats, warmup=10)
    return {name: (statistics.median(r), r) for name, r in rates.items()}


def bench_eval(args, device) -> dict:
    """10 episodes x 1000 steps of Hopper-v5 (termination off, so every episode runs the full 1000 steps)
    with a paper-size policy: the batched Evaluator vs one episode after another (batch-1 policy calls)."""
    import gymnasium as gym
    import numpy as np
    from plas.evaluation import Evaluator, inference_threads

    episodes, length = 10, 1000
    torch.manual_seed(0)
    policy = make_policy(CVAE(STATE_DIM, ACTION_DIM, 2 * ACTION_DIM, (750, 750), 1.0).to(device)).policy

    def make():
        return gym.make("Hopper-v5", terminate_when_unhealthy=False, max_episode_steps=length)

    def one_after_another() -> float:
        env = make()
        start = time.perf_counter()
        # the same thread setting as the Evaluator's, so the ratio is batching alone
        with torch.inference_mode(), inference_threads(device):
            for i in range(episodes):
                obs, _ = env.reset(seed=10_000 + i)
                done = False
                while not done:
                    a = policy(torch.as_tensor(obs, dtype=torch.float32, device=device)[None]).cpu().numpy()[0]
                    obs, _, term, trunc, _ = env.step(a)
                    done = term or trunc
        env.close()
        return time.perf_counter() - start

    evaluator = Evaluator("Hopper-v5", episodes, 0, device, length)
    for env in evaluator.envs:
        env.close()
    evaluator.envs = [make() for _ in range(episodes)]

    def batched() -> float:
        start = time.perf_counter()
        returns = evaluator(policy)
        assert len(returns) == episodes and np.isfinite(returns).all()
        return time.perf_counter() - start

    times = {"one after another": [], "batched (plas Evaluator)": []}
    for _ in range(max(1, min(args.repeats, 3))):
        times["one after another"].append(one_after_another())
        times["batched (plas Evaluator)"].append(batched())
    evaluator.close()
    return {name: (statistics.median(t), t) for name, t in times.items()}


LOAD_CHILD = r'''
import json, resource, sys, time
t0 = time.perf_counter()
import torch
from hydra import compose, initialize_config_dir
from plas.app import CONFIG_DIR
from plas.runner import Prepared
from plas.data import TensorBuffer
from plas.algorithm import CVAE, CVAETrainer, PolicyTrainer
path, steps = sys.argv[1], int(sys.argv[2])
with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
    cfg = compose(config_name="config", overrides=["dataset=hopper-medium", f"dataset.path={path}",
                                                   "dataset.env_id=null", "eval.episodes=0"])
t1 = time.perf_counter()
p = Prepared(cfg)
buf = TensorBuffer.from_transitions(p.data, device="cpu", seed=0)
t2 = time.perf_counter()
rss_loaded = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
cvae = CVAE(p.data.obs_dim, p.data.action_dim, 6, [750, 750], 1.0)
ct = CVAETrainer(cvae, 1e-4, 0.5)
for _ in range(steps):
    ct.update(buf.sample(100))
pt = PolicyTrainer(cvae, p.data.obs_dim, p.data.action_dim, hidden=[400, 300], perturbation_hidden=[400, 300],
                   max_latent_action=2.0, epsilon=0.0, actor_lr=1e-4, critic_lr=1e-3, discount=0.99, tau=0.005,
                   lmbda=1.0)
for _ in range(steps):
    pt.update(buf.sample(100))
print("LOAD_RESULT " + json.dumps({"load_s": t2 - t1, "imports_s": t1 - t0, "transitions": len(buf),
      "rss_after_load_mb": rss_loaded / 1024, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
'''


def write_d4rl_file(path: Path, n: int, seed: int = 0) -> None:
    """A D4RL-layout HDF5 file of n Hopper-sized transitions (episodes of 1000 steps ending in time-outs)."""
    import h5py
    import numpy as np

    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as f:
        f["observations"] = rng.standard_normal((n, STATE_DIM), dtype=np.float32)
        f["next_observations"] = rng.standard_normal((n, STATE_DIM), dtype=np.float32)
        f["actions"] = rng.uniform(-1, 1, (n, ACTION_DIM)).astype(np.float32)
        f["rewards"] = rng.standard_normal(n, dtype=np.float32)
        f["terminals"] = np.zeros(n, dtype=bool)
        timeouts = np.zeros(n, dtype=bool)
        timeouts[999::1000] = True
        f["timeouts"] = timeouts


def bench_load(args) -> dict:
    """A 2M-transition file through the runner's own loading (Prepared: read, validate, qlearning
    transitions, fingerprint) into the TensorBuffer, then 200 CVAE + 200 policy steps at paper sizes, in a
    fresh process; its peak resident memory (ru_maxrss) is the training process's."""
    n = args.load_transitions
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "hopper-2m.hdf5"
        write_d4rl_file(path, n)
        size_mb = path.stat().st_size / 2**20
        out = subprocess.run([sys.executable, "-c", LOAD_CHILD, str(path), "200"], capture_output=True, text=True,
                             env={**os.environ, "OMP_NUM_THREADS": str(torch.get_num_threads())})
        lines = [ln for ln in out.stdout.splitlines() if ln.startswith("LOAD_RESULT ")]
        if out.returncode != 0 or not lines:
            raise RuntimeError(f"load benchmark failed: {out.stderr.strip().splitlines()[-1:]}")
        return {**json.loads(lines[0][len("LOAD_RESULT "):]), "file_mb": size_mb}


def _machine() -> str:
    try:
        model = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        model = "unknown CPU"
    return f"{model}, {os.cpu_count()} logical CPUs, load average {os.getloadavg()[0]:.2f} at start"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="steps per repeat and candidate")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch-size", type=int, default=100)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's, = cores)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--d3rlpy-python", default=None,
                        help=f"interpreter with d3rlpy 2.8.1 (default: {D3RLPY_VENV}/bin/python, made if missing)")
    parser.add_argument("--no-d3rlpy", action="store_true")
    parser.add_argument("--no-flush-denormals", action="store_true",
                        help="leave subnormal floats on (this project flushes them by default: flush_denormals)")
    parser.add_argument("--d3rlpy-flush-denormals", action="store_true",
                        help="give d3rlpy FTZ/DAZ too (it does not set it itself)")
    parser.add_argument("--sections", default="train,bounds,denormals,batched,eval,load")
    parser.add_argument("--load-transitions", type=int, default=2_000_000)
    parser.add_argument("--long-steps", type=int, default=20000,
                        help="steps per phase and candidate in the long section (a multiple of 1000)")
    parser.add_argument("--denormal-steps", type=int, default=4000,
                        help="steps per trainer in the denormals section (a multiple of 1000; less for a smoke test)")
    parser.add_argument("--json", default=None, help="also write the results to this JSON file")
    parser.add_argument("--clock", choices=sorted(CLOCK), default="wall",
                        help="wall time, or the process's CPU time (only with --threads 1; training sections)")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    flushed = False if args.no_flush_denormals else flush_denormals(True)
    if args.clock == "cpu" and torch.get_num_threads() != 1:
        parser.error("--clock cpu needs --threads 1 (with more threads CPU time is not time per step)")
    global clock
    clock = CLOCK[args.clock]
    sections = set(args.sections.split(","))
    device = torch.device(args.device)
    print(f"torch {torch.__version__}, device {device}, threads {torch.get_num_threads()}, batch {args.batch_size}, "
          f"CVAE (750, 750), actor/critic (400, 300); {_machine()}; {args.clock} clock; subnormals flushed: "
          f"plas {flushed}, d3rlpy {args.d3rlpy_flush_denormals}", flush=True)
    results: dict = {"torch": torch.__version__, "threads": torch.get_num_threads(), "machine": _machine(),
                     "clock": args.clock, "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
                     "flush_denormals": flushed, "d3rlpy_flush_denormals": args.d3rlpy_flush_denormals}
    buffer = synthetic_buffer(device)
    if "train" in sections:
        with d3rlpy_for(args, device) as d3:
            if d3 is not None:
                results["d3rlpy"] = d3.info
            rows = bench_train(args, device, buffer, d3)
        print(f"\n== training: gradient steps/s, median of {args.repeats} x {args.steps} steps (round-robin)")
        print("ratios: median over repeats of the per-repeat ratio (a repeat measures all candidates back to back)")
        print(f"{'phase':<22}{'candidate':<36}{'steps/s':>9}{'vs plain':>10}{'vs d3rlpy':>11}")
        ref = {(ph, nm): rs for ph, nm, _, rs in rows}

        def ratio(rs, other):
            return statistics.median(a / b for a, b in zip(rs, other, strict=True)) if other else float("nan")

        for phase, name, rate, rs in rows:
            plain = ref.get((phase, "plain loop"))
            d3r = next((r for (ph, nm), r in ref.items() if ph == phase and nm.startswith("d3rlpy")), None)
            print(f"{phase:<22}{name:<36}{rate:>9.1f}{ratio(rs, plain):>10.2f}{ratio(rs, d3r):>11.2f}")
        results["train"] = [{"phase": ph, "candidate": nm, "median": r, "rates": rs} for ph, nm, r, rs in rows]
    if "bounds" in sections:
        rows = bench_bounds(args, device, buffer)
        print(f"\n== where a step's time goes: ms per step, median of {args.repeats} x {args.steps} "
              "(replays of the step's own products / optimiser kernels)")
        print(f"{'phase':<8}{'precision':<11}{'step':>7}{'products':>10}{'optimiser':>11}{'other':>7}"
              f"{'python':>8}{'8-unit':>8}{'steps/s':>9}{'kernels':>9}{'bound':>8}")
        for r in rows:
            print(f"{r['phase']:<8}{r['precision']:<11}{r['step_ms']:>7.2f}{r['products_ms']:>10.2f}"
                  f"{r['optimiser_ms']:>11.2f}{r['other_ms']:>7.2f}{r['python_ms']:>8.2f}{r['tiny_step_ms']:>8.2f}"
                  f"{r['steps_per_s']:>9.1f}{r['kernels_steps_per_s']:>9.1f}{r['bound_steps_per_s']:>8.1f}")
        print("other: every other torch call of the step (elementwise, reductions, cat, views, sampling), replayed; "
              "python = step - the three; 8-unit: the same step with 8-unit networks (Python and dispatch)")
        print("kernels = 1000 / (products + optimiser + other): these kernels with no Python; "
              "bound = 1000 / (products + optimiser)")
        results["bounds"] = rows
    if "long" in sections:
        # fresh batches for a long run: 1,000 pre-sampled ones, cycled (d3rlpy's own sampling left out)
        with d3rlpy_for(args, device, n_batches=1000) as d3:
            lg = bench_long(args, device, buffer, d3)
        print(f"\n== along a run: steps/s per {min(1000, args.long_steps)} steps over the first {args.long_steps} "
              "steps of each phase (alternating chunks of 500)")
        _print_stretches(lg, 14)
        results["long"] = lg
    if "denormals" in sections:
        dn = bench_denormals(args, device, buffer)
        print(f"\n== subnormal floats: steps/s per {min(1000, args.denormal_steps)} steps along the first "
              f"{args.denormal_steps} steps of a "
              "run, flushed (FTZ/DAZ) vs not")
        _print_stretches(dn, 13)
        results["denormals"] = dn
    if "batched" in sections:
        b = bench_batched(args, device, buffer)
        ratio = statistics.median(x / y for x, y in zip(b["batched"][1], b["sequential"][1], strict=True))
        print("\n== batched policies: 4 members (max latent action 0.5, 1, 2, 3) on one CVAE, summed policy steps/s")
        for name, (rate, _) in b.items():
            print(f"{name:<22}{rate:>9.1f}")
        print(f"batched / sequential (median of per-repeat ratios): {ratio:.2f}")
        results["batched"] = {name: {"median": r, "rates": rs} for name, (r, rs) in b.items()} | {"ratio": ratio}
    if "eval" in sections:
        e = bench_eval(args, device)
        ratio = e["one after another"][0] / e["batched (plas Evaluator)"][0]
        print("\n== evaluation: 10 episodes x 1000 steps, Hopper-v5, seconds (median)")
        for name, (sec, _) in e.items():
            print(f"{name:<28}{sec:>8.2f}")
        print(f"speed-up batched: {ratio:.2f}")
        results["eval"] = {name: {"median_s": s, "times": ts} for name, (s, ts) in e.items()} | {"speedup": ratio}
    if "load" in sections:
        r = bench_load(args)
        print(f"\n== data: {r['transitions']} transitions ({r['file_mb']:.0f} MB HDF5)")
        print(f"load (read + validate + transitions + fingerprint + buffer): {r['load_s']:.2f} s")
        print(f"peak RSS after loading {r['rss_after_load_mb']:.0f} MB; after 200 CVAE + 200 policy steps "
              f"{r['peak_rss_mb']:.0f} MB")
        results["load"] = r
    results["self_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
