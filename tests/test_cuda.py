"""The GPU path, on a GPU: marked `cuda` and skipped where torch sees no CUDA device (`python -m pytest -m
cuda`; `python -m plas.bench --suite gpu` runs them first).

On CUDA, as the CPU tests prove on the CPU: the fast updates equal the readable reference, batched members
equal separate runs, bf16 and tf32 steps stay close to fp32, and the `plas` command trains, resumes and
evaluates; and, CUDA only, a step captured in a CUDA graph (plas.algo.fast.graphs) equals the uncaptured step,
alone, with a perturbation layer, with bf16, and batched, and a whole run with graphs equals one without.
"""

import copy
import csv
import json
import subprocess

import pytest
import torch
from conftest import PLAS, cvae_trainer, policy_trainer, write_d4rl_file

from plas.algo.fast.batched import BatchedPolicyTrainer
from plas.algo.fast.graphs import GraphedStep
from plas.algo.networks import CVAE
from plas.data.batch import TensorBuffer

pytestmark = [pytest.mark.cuda,
              pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]

DEV = torch.device("cuda")
S, A = 11, 3


def buffer(seed=0, n=2000):
    g = torch.Generator().manual_seed(123)
    return TensorBuffer.from_arrays(torch.randn(n, S, generator=g), torch.rand(n, A, generator=g) * 2 - 1,
                                    torch.randn(n, generator=g), torch.randn(n, S, generator=g),
                                    (torch.rand(n, generator=g) > 0.9).float(), device=DEV, seed=seed)


def new_cvae(hidden=(64, 64), seed=0):
    torch.manual_seed(seed)
    return CVAE(S, A, 2 * A, list(hidden), 1.0).to(DEV)


def new_policy(cvae, epsilon=0.0, mla=2.0, seed=1, precision="fp32", impl="fast", hidden=(64, 64)):
    torch.manual_seed(seed)
    return policy_trainer(cvae, S, A, hidden=list(hidden), perturbation_hidden=list(hidden),
                          max_latent_action=mla, epsilon=epsilon, actor_lr=1e-3, critic_lr=1e-3,
                          discount=0.99, tau=0.005, lmbda=0.75,
                          precision=precision, impl=impl)


def floats(metrics):
    return {k: v.float().cpu().tolist() for k, v in metrics.items()}


def assert_close(a: dict, b: dict, rel=1e-5, abs_=1e-6, where=""):
    assert a.keys() == b.keys()
    for k in a:
        assert a[k] == pytest.approx(b[k], rel=rel, abs=abs_), (where, k)


def assert_same_params(m1, m2, atol=1e-6):
    for (n, a), b in zip(m1.named_parameters(), m2.parameters(), strict=True):
        assert a.device.type == "cuda" and torch.allclose(a, b, atol=atol, rtol=1e-5), n


# ---- the fast updates equal the reference on CUDA ----------------------------------------------------------
# (comparisons across implementations or member counts run other matmul shapes, so other cuBLAS kernels:
# their tolerances allow rounding; a captured step runs the uncaptured step's own kernels: tight tolerances)
def test_fast_cvae_step_equals_reference_on_cuda():
    c1 = new_cvae()
    c2 = copy.deepcopy(c1)
    fast, ref = cvae_trainer(c1, 1e-3, 0.5), cvae_trainer(c2, 1e-3, 0.5, impl="reference")
    buf = buffer()
    for i in range(5):
        b = buf.sample(64)
        torch.cuda.manual_seed(10 + i)  # the same reparameterisation noise for both
        o1 = floats(fast.update(b))
        torch.cuda.manual_seed(10 + i)
        o2 = floats(ref.update(b))
        assert_close(o1, o2, rel=1e-4, abs_=1e-5, where=i)
    assert_same_params(c1, c2, atol=1e-4)


@pytest.mark.parametrize("epsilon", [0.0, 0.1])
def test_fast_policy_step_equals_reference_on_cuda(epsilon):
    cvae = new_cvae()
    fast, ref = new_policy(cvae, epsilon), new_policy(cvae, epsilon, impl="reference")
    buf = buffer()
    for i in range(5):
        b = buf.sample(64)
        assert_close(floats(fast.update(b)), floats(ref.update(b)), rel=1e-4, abs_=1e-5, where=i)
    s1, s2 = fast.state_dict(), ref.state_dict()  # the critics compared in the reference's layout
    for net in ("policy", "critic", "critic_target"):
        assert list(s1[net]) == list(s2[net]), net
        for name, a in s1[net].items():
            assert a.device.type == "cuda", (net, name)
            assert torch.allclose(a, s2[net][name], atol=1e-4, rtol=1e-5), (net, name)


# ---- batched members equal separate runs on CUDA -----------------------------------------------------------
@pytest.mark.parametrize("epsilon,shared", [(0.0, True), (0.1, False)])
def test_batched_members_equal_separate_runs_on_cuda(epsilon, shared):
    cvaes = [new_cvae(seed=0), new_cvae(seed=1)]
    specs = [(0.5, 1, 0), (2.0, 2, 0 if shared else 1), (1.0, 3, 0)]  # (max latent action, seed, cvae)
    separate = [new_policy(cvaes[c], epsilon, mla, seed) for mla, seed, c in specs]
    batched = BatchedPolicyTrainer([new_policy(cvaes[c], epsilon, mla, seed) for mla, seed, c in specs])
    assert batched.shared_decoder is shared
    buf = buffer()
    gens_sep = [torch.Generator(device=DEV).manual_seed(seed) for _, seed, _ in specs]
    gens_bat = [torch.Generator(device=DEV).manual_seed(seed) for _, seed, _ in specs]
    for step in range(10):
        outs = []
        for t, g in zip(separate, gens_sep, strict=True):
            buf.generator = g
            outs.append(floats(t.update(buf.sample(32))))
        out_b = floats(batched.update(buf.sample_members(gens_bat, 32)))
        for k, o in enumerate(outs):
            assert_close(o, {key: v[k] for key, v in out_b.items()}, rel=1e-4, abs_=1e-5, where=(step, k))
    for t, m in zip(separate, batched.members, strict=True):
        assert_same_params(t.policy, m.policy, atol=1e-4)
        assert_same_params(t.critic, m.critic, atol=1e-4)


# ---- bf16 and tf32 -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("precision", ["bf16", "tf32"])
@pytest.mark.parametrize("phase", ["cvae", "policy"])
def test_reduced_precision_step_is_close_to_fp32_on_cuda(phase, precision):
    before = getattr(torch.backends.cuda.matmul, "fp32_precision", None)
    buf = buffer()
    b = buf.sample(128)
    outs = []
    for p in ("fp32", precision):
        if phase == "cvae":
            t = cvae_trainer(new_cvae(), 1e-3, 0.5, precision=p)
            torch.cuda.manual_seed(3)
        else:
            t = new_policy(new_cvae(), 0.1, precision=p)
        outs.append(floats(t.update(b)))
    # bf16 has 8 mantissa bits, tf32 10: ~0.4 % / 0.1 % per product, a few % through the network at most
    assert_close(outs[1], outs[0], rel=0.05, abs_=0.02)
    assert getattr(torch.backends.cuda.matmul, "fp32_precision", None) == before  # tf32: for the step only


# ---- CUDA graphs: the captured step equals the uncaptured step ---------------------------------------------
def _trainer_and_step(kind: str, buf: TensorBuffer, precision="fp32"):
    """(trainer, step function, generators) of one freshly built trainer; the same draws every time."""
    if kind == "cvae":
        t = cvae_trainer(new_cvae(), 1e-3, 0.5, precision=precision)
        return t, (lambda: t.update(buf.sample(64))), [buf.generator], (t.cvae,)
    if kind == "batched":
        cvae = new_cvae()
        members = [new_policy(cvae, 0.0, mla, seed, precision=precision)
                   for mla, seed in ((0.5, 1), (1.0, 2), (3.0, 3))]
        t = BatchedPolicyTrainer(members)
        gens = [torch.Generator(device=DEV).manual_seed(s) for s in (1, 2, 3)]
        return t, (lambda: t.update(buf.sample_members(gens, 64))), gens, tuple(m.policy for m in members)
    t = new_policy(new_cvae(), 0.1 if kind == "policy+perturbation" else 0.0, precision=precision)
    return t, (lambda: t.update(buf.sample(64))), [buf.generator], (t.policy, t.critic, t.critic_target)


@pytest.mark.parametrize("kind,precision", [("cvae", "fp32"), ("policy", "fp32"),
                                            ("policy+perturbation", "fp32"), ("batched", "fp32"),
                                            ("cvae", "bf16"), ("policy", "tf32")])
def test_graphed_step_equals_uncaptured_step(kind, precision):
    runs = []
    for graphed in (False, True):
        torch.cuda.manual_seed(7)  # the CVAE's noise comes from the default CUDA generator
        buf = buffer(seed=5)
        trainer, step, gens, modules = _trainer_and_step(kind, buf, precision)
        update = GraphedStep(step, gens, warmup=3) if graphed else step
        losses = [floats(update()) for _ in range(12)]  # 3 eager, 1 captured and replayed, 8 replays
        if graphed:
            assert update.graph is not None and update.calls == 12
        runs.append((losses, modules, buf.generator.get_state()))
    (l0, m0, g0), (l1, m1, g1) = runs
    for i, (a, b) in enumerate(zip(l0, l1, strict=True)):
        assert_close(a, b, rel=1e-5, abs_=1e-6, where=i)
    for a, b in zip(m0, m1, strict=True):
        assert_same_params(a, b, atol=1e-6)
    assert torch.equal(g0, g1)  # the graph advanced the buffer's generator exactly as the eager draws did


def test_graph_replays_change_the_batch_each_step():
    buf = buffer()
    out = {}

    def step():
        out["b"] = buf.sample(16)
        return {"x": out["b"].state.sum()}

    graphed = GraphedStep(step, [buf.generator], warmup=1)
    sums = [graphed()["x"].item() for _ in range(5)]
    assert len(set(sums)) == 5  # each replay draws new indices (the generator is registered with the graph)


# ---- the `plas` command with device=cuda -------------------------------------------------------------------
def run_plas(args, env):
    proc = subprocess.run(PLAS + list(args), env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, \
        f"plas failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def _summary(run_dir):
    return json.loads((run_dir / "summary.json").read_text())


def test_plas_run_trains_resumes_and_evaluates_on_cuda(tmp_path, plas_env):
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=400, episode_len=100)
    common = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=2",
              "device=cuda"]
    full = tmp_path / "full"
    out = run_plas(common + [f"hydra.run.dir={full}"], plas_env)
    assert "on cuda" in out.stdout and "CVAE phase: trained and cached" in out.stdout
    s_full = _summary(full)
    assert s_full["status"] == "completed" and s_full["device"].startswith("cuda")
    assert [int(r["step"]) for r in csv.DictReader(open(full / "eval.csv"))] == [25, 50]
    # interrupted after 25 policy steps (its checkpoint kept), then resumed: the uninterrupted run's result
    resumed = tmp_path / "resumed"
    run_plas(common + ["policy.steps=25", f"hydra.run.dir={resumed}"], plas_env)
    (resumed / "summary.json").unlink()
    out = run_plas(common + [f"hydra.run.dir={resumed}"], plas_env)
    assert "resuming from step 25" in out.stdout
    s = _summary(resumed)
    # (steps 26-28 run eagerly in the resumed run and replayed in the other: equal up to rounding at most)
    assert s["status"] == "completed" and s["final_return"] == pytest.approx(s_full["final_return"], rel=1e-3,
                                                                             abs=1e-3)
    # without CUDA graphs (and a CVAE trained afresh, in another cache): the same losses and evaluations
    env = dict(plas_env, PLAS_CVAE_CACHE=str(tmp_path / "cache-eager"))
    eager = tmp_path / "eager"
    run_plas(common + ["cvae.cuda_graph=false", "policy.cuda_graph=false", f"hydra.run.dir={eager}"], env)
    s_eager = _summary(eager)
    assert s_eager["settings_digest"] == s_full["settings_digest"]
    assert s_eager["cvae_key"] == s_full["cvae_key"]
    log_g = [json.loads(x) for x in (full / "train_log.jsonl").read_text().splitlines()]
    log_e = [json.loads(x) for x in (eager / "train_log.jsonl").read_text().splitlines()]
    assert [(r["phase"], r["step"]) for r in log_g] == [(r["phase"], r["step"]) for r in log_e]
    for a, b in zip(log_g, log_e, strict=True):
        for key in a:
            if key.startswith("train/"):
                assert a[key] == pytest.approx(b[key], rel=1e-4, abs=1e-5), (a["phase"], a["step"], key)
    assert s_eager["final_return"] == pytest.approx(s_full["final_return"], rel=1e-3, abs=1e-3)


def test_run_batched_on_cuda_equals_a_separate_run(tmp_path, monkeypatch):
    from plas.train.batched import compose_members, run_batched
    from plas.train.runner import run

    monkeypatch.setenv("PLAS_CVAE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("PLAS_DATA_DIR", str(tmp_path / "datasets"))
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=400, episode_len=100)
    common = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=1",
              "device=cuda"]
    cfgs, members = compose_members(common, ["policy.max_latent_action=1,2"])
    dirs = [tmp_path / "batched" / str(k) for k in range(2)]
    summaries = run_batched(cfgs, dirs, [common + m for m in members])
    assert [s["status"] for s in summaries] == ["completed", "completed"]
    alone = run(cfgs[1], tmp_path / "alone")
    # K = 2 stacked members and one run use other matmul shapes (other cuBLAS kernels): equal to rounding
    assert summaries[1]["final_return"] == pytest.approx(alone["final_return"], rel=1e-3, abs=1e-3)
    pb = torch.load(dirs[1] / "checkpoints" / "final_policy.pt")
    pa = torch.load(tmp_path / "alone" / "checkpoints" / "final_policy.pt")
    assert all(torch.allclose(pb[k], pa[k], atol=1e-4) for k in pa)
