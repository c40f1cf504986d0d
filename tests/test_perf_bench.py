"""The benchmark's own code paths run and report what they claim to (tiny step counts; no timing asserted)."""

import json

import pytest
import torch

from plas.bench.__main__ import main


# Slow: the benchmark is a leaf nothing imports; its JSON and projection arithmetic are tested in
# tests/test_perf_gpu.py
@pytest.mark.slow
def test_bench_sections_run_and_report(tmp_path, capsys):
    out = tmp_path / "bench.json"
    threads = torch.get_num_threads()
    try:
        main(["--sections", "train,bounds,denormals,long", "--steps", "2", "--repeats", "1", "--no-d3rlpy",
                    "--denormal-steps", "4", "--long-steps", "3", "--threads", "1", "--json", str(out)])
    finally:
        torch.set_num_threads(threads)
    res = json.loads(out.read_text())
    assert res["flush_denormals"] is True
    names = {(r["phase"], r["candidate"]) for r in res["train"]}
    assert {("cvae", "plas fp32"), ("policy", "plas fp32"), ("cvae", "plain loop"), ("policy", "plain loop"),
            ("cvae", "plas fp32 impl=reference"), ("policy", "plas fp32 impl=reference"),
            ("policy+perturbation", "plas fp32")} <= names
    assert all(r["median"] > 0 for r in res["train"])
    rows = {(r["phase"], r["precision"]): r for r in res["bounds"]}
    assert set(rows) == {(p, q) for p in ("cvae", "policy") for q in ("fp32", "bf16")}
    # one CVAE step: forward, input and weight gradients of both 750x750 layers at least, plus small layers
    assert rows[("cvae", "fp32")]["n_products"] >= 12 and rows[("policy", "fp32")]["n_products"] >= 20
    for r in rows.values():
        assert r["products_ms"] > 0 and r["optimiser_ms"] > 0 and r["other_ms"] > 0
        assert r["bound_steps_per_s"] > r["kernels_steps_per_s"]  # the bound leaves out the other kernels
        assert r["tiny_step_ms"] > 0
    for phase in ("cvae", "policy"):
        assert set(res["denormals"][phase]) == {"flushed", "not flushed"}
        assert all(len(v) == 1 and v[0] > 0 for v in res["denormals"][phase].values())
    assert {p: list(v) for p, v in res["long"].items()} == {"cvae": ["plas fp32"], "policy": ["plas fp32"]}
    assert all(len(r) == 1 and r[0] > 0 for v in res["long"].values() for r in v.values())
    printed = capsys.readouterr().out
    assert "where a step's time goes" in printed and "subnormal floats" in printed


@pytest.mark.slow  # the bench's other sections; the test above keeps the bench in the default run
def test_bench_batched_eval_load_sections_run_and_report(tmp_path, capsys):
    out = tmp_path / "bench.json"
    threads = torch.get_num_threads()
    try:
        main(["--sections", "batched,eval,load", "--steps", "2", "--repeats", "1", "--no-d3rlpy",
              "--threads", "1", "--load-transitions", "3000", "--json", str(out)])
    finally:
        torch.set_num_threads(threads)
    res = json.loads(out.read_text())
    assert set(res["batched"]) == {"sequential", "batched", "ratio"}
    assert all(res["batched"][k]["median"] > 0 for k in ("sequential", "batched"))
    assert res["eval"]["speedup"] > 0 and len(res["eval"]["one after another"]["times"]) == 1
    # the child process (python -m plas.bench.load_child) loaded the file through RunInputs: 3 x 1000 steps
    assert res["load"]["transitions"] == 3000 - 3
    assert res["load"]["peak_rss_mb"] >= res["load"]["rss_after_load_mb"]
    printed = capsys.readouterr().out
    assert "batched policies" in printed and "evaluation" in printed
    assert "== data: 2997 transitions" in printed
