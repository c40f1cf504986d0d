"""The GPU path's CPU-side logic (tests/test_cuda.py runs it on a GPU): the device-dependent settings and
their refusals, the CUDA graph wrapper's bookkeeping on fake CUDA objects, tf32's plumbing, the gpu benchmark
suite's refusal without CUDA, its JSON layout and its Figure 6 projection, and `plas-sweep batched`."""

import contextlib
import copy
import json

import pytest
import torch
from conftest import cvae_trainer

import plas.bench.gpu as gpu
from plas.algo.fast.graphs import GraphedStep
from plas.algo.networks import CVAE
from plas.bench.__main__ import main as bench_main
from plas.config import SettingError, check_overrides, compose, settings_digest
from plas.data.batch import Batch
from plas.train.cvae_cache import cvae_key
from plas.train.modes import check_device_settings, cuda_graph_on

CPU, CUDA = torch.device("cpu"), torch.device("cuda")  # CUDA only as a device to resolve against: never used


# ---- settings ----------------------------------------------------------------------------------------------
def test_cuda_graph_auto_means_off_on_cpu_and_true_is_refused_in_one_line():
    cfg = compose(["experiment=debug"])
    assert cfg.cvae.cuda_graph == cfg.policy.cuda_graph == "auto"
    assert not cuda_graph_on(cfg, "cvae", CPU) and not cuda_graph_on(cfg, "policy", CPU)
    check_device_settings(cfg, CPU)
    for phase in ("cvae", "policy"):
        with pytest.raises(SettingError) as e:
            check_device_settings(compose(["experiment=debug", f"{phase}.cuda_graph=true"]), CPU)
        msg = str(e.value)
        assert "\n" not in msg and f"setting '{phase}.cuda_graph' is true but the run is on cpu" in msg
    assert not cuda_graph_on(compose([f"{'cvae'}.cuda_graph=false"]), "cvae", CPU)


def test_cuda_graph_needs_the_fast_step():
    cfg = compose(["cvae.impl=reference", "cvae.cuda_graph=auto"])
    assert not cuda_graph_on(cfg, "cvae", CUDA)  # auto: off with the reference implementation
    with pytest.raises(SettingError, match="'cvae.impl' is reference"):
        cuda_graph_on(compose(["cvae.impl=reference", "cvae.cuda_graph=true"]), "cvae", CUDA)


def test_cuda_graph_values_and_tf32_on_cpu():
    check_overrides(["cvae.cuda_graph=true", "policy.cuda_graph=False", "cvae.cuda_graph=auto"])
    with pytest.raises(SettingError, match="'policy.cuda_graph' must be auto, true or false"):
        check_overrides(["policy.cuda_graph=sometimes"])
    with pytest.raises(SettingError, match="'policy.precision' is tf32, a CUDA mode, but the run is on cpu"):
        check_device_settings(compose(["policy.precision=tf32"]), CPU)


def test_cuda_graph_changes_neither_digest_nor_cvae_cache_key():
    base, off = compose([]), compose(["cvae.cuda_graph=false", "policy.cuda_graph=true"])
    assert settings_digest(base) == settings_digest(off)
    assert cvae_key("fp", base, 11, 3, 1.0) == cvae_key("fp", off, 11, 3, 1.0)
    assert settings_digest(compose(["policy.precision=tf32"])) != settings_digest(base)  # tf32 is a result


def test_tf32_step_is_the_fp32_step_on_cpu_and_leaves_the_mode_alone():
    before = getattr(torch.backends.cuda.matmul, "fp32_precision", None)
    torch.manual_seed(0)
    c1 = CVAE(5, 2, 4, [16, 16], 1.0)
    c2 = copy.deepcopy(c1)
    t32, ttf = cvae_trainer(c1, 1e-3, 0.5), cvae_trainer(c2, 1e-3, 0.5, precision="tf32")
    g = torch.Generator().manual_seed(0)
    b = Batch(torch.randn(8, 5, generator=g), torch.rand(8, 2, generator=g), torch.zeros(8, 1),
              torch.randn(8, 5, generator=g), torch.ones(8, 1))
    torch.manual_seed(1)
    o1 = t32.update(b)
    torch.manual_seed(1)
    o2 = ttf.update(b)
    assert all(torch.equal(o1[k], o2[k]) for k in o1)  # CPU matmuls have no TF32
    assert getattr(torch.backends.cuda.matmul, "fp32_precision", None) == before


# ---- the graph wrapper, on fake CUDA objects ---------------------------------------------------------------
class _FakeStream:
    waits = 0

    def wait_stream(self, other):
        _FakeStream.waits += 1


class _FakeGraph:
    def __init__(self):
        self.generators, self.replays = [], 0

    def register_generator_state(self, g):
        self.generators.append(g)

    def replay(self):
        self.replays += 1


@pytest.fixture
def fake_cuda(monkeypatch):
    """torch.cuda's stream and graph objects replaced: a "capture" runs the step eagerly, a replay counts."""
    monkeypatch.setattr(torch.cuda, "Stream", _FakeStream)
    monkeypatch.setattr(torch.cuda, "current_stream", lambda: _FakeStream())
    monkeypatch.setattr(torch.cuda, "stream", lambda s: contextlib.nullcontext())
    monkeypatch.setattr(torch.cuda, "CUDAGraph", _FakeGraph)
    monkeypatch.setattr(torch.cuda, "graph", lambda g, stream=None: contextlib.nullcontext())


def test_graphed_step_warms_up_captures_once_then_replays(fake_cuda):
    calls = []

    def step():
        calls.append(len(calls))
        return {"loss": torch.tensor(float(len(calls)))}

    gens = [torch.Generator(), torch.Generator()]
    g = GraphedStep(step, gens, warmup=2)
    outs = [g() for _ in range(6)]
    assert len(calls) == 3  # 2 eager warm-up steps on the side stream, then the capture's one recording
    assert g.graph.generators == gens  # the buffer's generators, registered before the capture
    assert g.graph.replays == 4  # the capture's call replays (the recording does not run), then one per call
    assert [o["loss"].item() for o in outs] == [1.0, 2.0, 3.0, 3.0, 3.0, 3.0]  # the graph's static outputs
    assert _FakeStream.waits >= 4  # side stream after the current one, and back, around each warm-up step
    with pytest.raises(ValueError, match="warm-up"):
        GraphedStep(step, warmup=0)


def test_graphed_step_names_the_setting_when_the_capture_fails(fake_cuda):
    n = []

    def step():
        n.append(1)
        if len(n) > 1:
            raise RuntimeError("operation not permitted when stream is capturing")
        return {}

    g = GraphedStep(step, warmup=1, setting="policy.cuda_graph")
    g()
    with pytest.raises(RuntimeError, match=r"capture of the training step failed .*policy.cuda_graph=false"):
        g()


# ---- the gpu benchmark suite -------------------------------------------------------------------------------
@pytest.mark.skipif(torch.cuda.is_available(), reason="the refusal is for machines without CUDA")
def test_gpu_suite_refuses_without_cuda_in_one_line(tmp_path, capsys):
    out = tmp_path / "gpu.json"
    with pytest.raises(SystemExit) as e:
        bench_main(["--suite", "gpu", "--json", str(out)])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("plas-bench: error: --suite gpu measures a CUDA device")
    assert not out.exists()


def test_gpu_suite_tiny_on_cpu_writes_its_layout(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(gpu, "MEMBERS", (1, 12))
    out = tmp_path / "gpu.json"
    threads = torch.get_num_threads()
    try:
        bench_main(["--suite", "gpu", "--device", "cpu", "--tiny", "--threads", "1", "--json", str(out)])
    finally:
        torch.set_num_threads(threads)
    res = json.loads(out.read_text())
    assert res["suite"] == "gpu" and res["tiny"] is True and res["device"] == "cpu"
    phases = {(r["phase"], r["precision"], r["cuda_graph"]): r for r in res["phases"]}
    assert set(phases) == {(p, q, g) for p in ("cvae", "policy") for q in ("fp32", "tf32", "bf16")
                           for g in (False, True)}
    assert all(r["steps_per_s"] > 0 for k, r in phases.items() if not k[2])
    assert all(r["skipped"] == "CUDA graphs need CUDA" for k, r in phases.items() if k[2])
    members = {(r["members"], r["precision"], r["cuda_graph"]): r for r in res["members"]}
    assert set(members) == {(k, q, g) for k in (1, 12) for q, g in gpu.MEMBER_MODES}
    k12 = members[(12, "fp32", False)]
    assert k12["cvaes"] == 3 and k12["member_steps_per_s"] == pytest.approx(12 * k12["steps_per_s"])
    assert res["eval"]["episodes"] == 2 and res["eval"]["seconds"] > 0
    d = res["projection"]["defaults"]
    assert d["cuda_graph"] is False and d["member_steps_per_s"] == k12["member_steps_per_s"]
    assert d["cvae_steps_per_s"] == phases[("cvae", "fp32", False)]["steps_per_s"]
    assert res["cuda_tests"] == {"skipped": "--tiny"}
    printed = capsys.readouterr().out
    assert "Figure 6 (defaults)" in printed and "40000 member-steps/s" in printed


def test_figure6_projection_arithmetic():
    p = gpu.project_figure6(cvae_steps_per_s=1000.0, member_steps_per_s=40_000.0, eval_seconds=1.0)
    assert p["cvae_hours"] == pytest.approx(36 * 5e5 / 1000 / 3600)  # 5 h
    assert p["policy_hours"] == pytest.approx(0.5)  # 144 x 5e5 member-steps at 40,000/s
    assert p["evaluations"] == 144 * 100 and p["eval_hours"] == pytest.approx(4.0)
    assert p["total_hours"] == pytest.approx(5 + 0.5 + 4) and p["member_steps_per_s_for_one_hour"] == 40_000
    assert gpu.project_figure6(1000.0, 40_000.0, None)["eval_hours"] is None
    phases = [{"phase": "cvae", "precision": "fp32", "cuda_graph": g, "steps_per_s": r} for g, r in
              ((False, 900.0), (True, 3000.0))] + [{"phase": "cvae", "precision": "bf16", "cuda_graph": True,
                                                    "steps_per_s": 4000.0}]
    members = [{"members": 12, "precision": "fp32", "cuda_graph": True, "member_steps_per_s": 20_000.0},
               {"members": 12, "precision": "tf32", "cuda_graph": True, "member_steps_per_s": 30_000.0},
               {"members": 64, "precision": "fp32", "cuda_graph": True, "member_steps_per_s": 80_000.0}]
    proj = gpu.projections(phases, members, {"seconds": 2.0})
    assert proj["defaults"]["cvae_steps_per_s"] == 3000.0
    assert proj["defaults"]["member_steps_per_s"] == 20_000.0
    assert proj["fastest"]["cvae_steps_per_s"] == 4000.0 and proj["fastest"]["member_steps_per_s"] == 30_000.0
    assert proj["policy_hours_if_grouped_by"]["64"] == pytest.approx(144 * 5e5 / 80_000 / 3600)


def test_parse_counts_reads_pytests_closing_line():
    out = "....F\n=== short test summary ===\n1 failed, 10 passed, 2 skipped, 3 warnings in 12.3s\n"
    assert gpu.parse_counts(out) == {"failed": 1, "passed": 10, "skipped": 2, "warning": 3}
    assert gpu.parse_counts("no tests ran") == {}
    assert gpu.parse_counts("2 errors in 1.0s") == {"error": 2}


# ---- plas-sweep batched ------------------------------------------------------------------------------------
def test_sweep_batched_groups_a_datasets_runs_into_one_process(capsys):
    from plas.cli.sweep import main

    assert main(["batched", "figure6", "dataset=hopper-medium", "seed=0,1", "--out", "OUT"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == ("plas-batched --members seed=0,1,0,1,0,1,0,1 --members policy.max_latent_action="
                        "0.5,0.5,1.0,1.0,2.0,2.0,3.0,3.0 --out OUT/hopper-medium dataset=hopper-medium "
                        "+sweep=figure6")
    assert lines[1].startswith("# 1 processes, 8 runs")


def test_sweep_batched_splits_latent_and_latent_p():
    from plas.sweeps.batched import batched_commands

    cmds = batched_commands("tables2-3", ["dataset=walker2d-medium", "seed=0"])
    assert [c[c.index("--out") + 1] for c in cmds] == ["outputs/batched/tables2-3/walker2d-medium-latent",
                                                       "outputs/batched/tables2-3/walker2d-medium-latent+p"]
    assert all(c.count("--members") == 1 for c in cmds)  # one seed, one epsilon each: nothing else varies
