"""The benchmark's own code paths run and report what they claim to (tiny step counts; no timing asserted)."""

import json

import torch

from plas import bench


def test_bench_sections_run_and_report(tmp_path, capsys):
    out = tmp_path / "bench.json"
    threads = torch.get_num_threads()
    try:
        bench.main(["--sections", "train,bounds,denormals,long", "--steps", "2", "--repeats", "1", "--no-d3rlpy",
                    "--denormal-steps", "4", "--long-steps", "3", "--threads", "1", "--json", str(out)])
    finally:
        torch.set_num_threads(threads)
    res = json.loads(out.read_text())
    assert res["flush_denormals"] is True
    names = {(r["phase"], r["candidate"]) for r in res["train"]}
    assert {("cvae", "plas fp32"), ("policy", "plas fp32"), ("cvae", "plain loop")} <= names
    assert all(r["median"] > 0 for r in res["train"])
    rows = {(r["phase"], r["precision"]): r for r in res["bounds"]}
    assert set(rows) == {(p, q) for p in ("cvae", "policy") for q in ("fp32", "bf16")}
    # one CVAE step: forward, input and weight gradients of both 750x750 layers at least, plus the small layers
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
