"""analysis tables: synthetic run directories, written with the runner's own writers, give the right rows,
means, standard deviations and counts; broken and unfinished runs are listed and left out."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import yaml
from omegaconf import OmegaConf

from analysis.__main__ import main
from analysis.runs import Metric, load_runs, paper_row
from plas.data.scores import normalized_score
from plas.train.run_dir import RunDirectory
from plas.train.runner import Run, RunState


class _Data:
    action_dim, obs_dim = 3, 11

    def __len__(self):
        return 1000


# the device-dependent settings Run checks
MODES = {"impl": "fast", "precision": "fp32", "cuda_graph": "auto"}


def write_run(
    path: Path,
    dataset: str,
    seed: int,
    returns: list[float],
    *,
    mla: float = 2.0,
    eps: float = 0.0,
    status: str = "completed",
    last_k: int = 2,
    every: int = 10,
    error: str | None = None,
    steps: int | None = None,
    actor_lr: float = 1e-4,
    baseline: float | None = 50.0,
    behaviour: float | None = None,
    fingerprint: str | None = None,
    identity: bool = True,
) -> Path:
    """A run directory as plas writes it: .hydra/config.yaml, then eval.csv and summary.json through the
    runner's own Run.summary and RunDirectory (so a change to their format shows up here), train_log.jsonl
    rows as the loop writes them. The settings digest is the runner's own over this config: runs that differ
    in steps, max latent action, epsilon or actor_lr are different configurations. baseline: the decoder
    baseline's mean return (+ the seed); behaviour: the data's behaviour return; identity=False: a summary
    from before runs had one."""
    cfg = OmegaConf.create(
        {
            "seed": seed,
            "device": "cpu",
            "dataset": {"name": dataset, "env_id": "Hopper-v5"},
            "policy": {
                "max_latent_action": mla,
                "steps": steps or every * max(len(returns), 1),
                "actor_lr": actor_lr,
                **MODES,
            },
            "perturbation": {"epsilon": eps},
            "cvae": {"steps": 10, "latent_dim": None, **MODES},
            "eval": {"last_k": last_k, "every": every},
        }
    )
    (path / ".hydra").mkdir(parents=True, exist_ok=True)
    OmegaConf.save(cfg, path / ".hydra" / "config.yaml")
    try:
        ref = normalized_score(dataset, 0.0) is not None
    except KeyError:
        ref = False
    score = (lambda r: normalized_score(dataset, r)) if ref else (lambda r: None)  # noqa: E731
    run = Run(cfg, path, SimpleNamespace(data=_Data(), files=["/data/x.hdf5"], dataset=cfg.dataset,
                                         max_action=1.0, fingerprint=fingerprint or f"fp-{dataset}"))
    if baseline is not None:
        b = baseline + seed
        run.baseline = {"return_mean": b, "return_std": 1.0, "normalized_score": score(b), "episodes": 2,
                        "returns": [b - 1, b + 1], "reused": False}
    if behaviour is not None:
        run.behaviour = {"returns": [behaviour], "normalized_scores": [score(behaviour)] if ref else None}
    evals = [
        {
            "step": every * (i + 1),
            "return_mean": float(r),
            "return_std": 1.0,
            "normalized_score": score(r),
            "episodes": 2,
            "wall_seconds": 1.0 + i,
        }
        for i, r in enumerate(returns)
    ]
    if evals:
        run.dir.write_evals(evals)
    for e in evals:
        run.dir.log(
            {"phase": "policy", "step": e["step"], "train/critic_loss": 0.5, "train/actor_loss": -1.0}
        )
    run.state = RunState(step=evals[-1]["step"] if evals else 0, evals=evals,
                         cvae_key=f"cvae-{dataset}-{seed}", cvae_reused=False, status=status, error=error)
    summary = run.summary()
    if not identity:
        RunDirectory(path).write_summary({k: v for k, v in summary.items()
                                          if k not in ("settings_digest", "data_fingerprint")})
    return path


def norm(dataset, r):
    return normalized_score(dataset, r)


@pytest.fixture
def runset(tmp_path):
    root = tmp_path / "multirun"
    hm = {0: [1000.0, 1200.0], 1: [1100.0, 1500.0], 2: [900.0, 1300.0]}
    for seed, rets in hm.items():
        write_run(root / f"hm{seed}", "hopper-medium", seed, rets)
    write_run(root / "hm_p0", "hopper-medium", 0, [1000.0, 2000.0], eps=0.05)
    write_run(root / "hm_p1", "hopper-medium", 1, [1000.0, 2200.0], eps=0.05)
    write_run(root / "hme_b", "hopper-medium-expert-b", 0, [3000.0, 3500.0])
    write_run(root / "hme_a", "hopper-medium-expert", 0, [3100.0, 3300.0])
    write_run(root / "local", "hopper-medium-local", 0, [800.0, 700.0])
    write_run(root / "maze", "maze2d-umaze", 0, [90.0, 110.0], mla=1.0)
    write_run(root / "failed", "hopper-medium", 7, [500.0], status="failed", error="RuntimeError: boom")
    write_run(root / "diverged", "hopper-medium", 8, [], status="diverged", error="policy phase diverged")
    write_run(root / "running", "hopper-medium", 9, [400.0], status="running")
    write_run(root / "pruned", "hopper-medium", 10, [400.0], status="pruned")
    (root / "crashed" / ".hydra").mkdir(parents=True)
    (root / "crashed" / ".hydra" / "config.yaml").write_text(
        "seed: 3\ndataset: {name: hopper-medium}\npolicy: {}\n"
    )
    (root / "collect_job" / ".hydra").mkdir(parents=True)  # another app's Hydra job: not a run, not reported
    (root / "collect_job" / ".hydra" / "config.yaml").write_text("collect: {level: medium}\n")
    (root / "garbled").mkdir()
    (root / "garbled" / "summary.json").write_text("{not json")
    return root


def _row(df: pd.DataFrame, dataset: str, data: str) -> pd.Series:
    sel = df[(df["dataset"] == dataset) & (df["data"].fillna("") == data)]
    assert len(sel) == 1, sel
    return sel.iloc[0]


def test_tables_rows_means_stds_counts(runset, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["tables", str(runset), str(tmp_path / "nowhere"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    t2, t3 = pd.read_csv(out / "table2.csv"), pd.read_csv(out / "table3.csv")
    finals = [1200.0, 1500.0, 1300.0]
    r = _row(t2, "hopper-medium", "hopper-medium")
    assert r["ours Latent mean"] == pytest.approx(np.mean(finals))
    assert r["ours Latent std"] == pytest.approx(np.std(finals, ddof=1))
    assert r["ours Latent n"] == 3
    assert r["ours Latent+P mean"] == pytest.approx(2100.0)
    assert r["ours Latent+P n"] == 2
    assert r["paper Latent"] == 1050.4 and r["paper BEAR"] == 1674.5
    assert r["Latent - paper"] == pytest.approx(np.mean(finals) - 1050.4)
    assert r["Latent+P - paper"] == pytest.approx(2100.0 - 1182.1)
    s = _row(t3, "hopper-medium", "hopper-medium")
    assert s["ours Latent mean"] == pytest.approx(np.mean([norm("hopper-medium", v) for v in finals]))
    assert s["Latent - paper"] == pytest.approx(s["ours Latent mean"] - 32.9)
    # (b) and (a) rows; the -local data has its own line under the same paper row
    assert _row(t2, "hopper-medium-expert(b)", "hopper-medium-expert-b")["ours Latent mean"] == 3500.0
    assert _row(t2, "hopper-medium-expert(a)", "hopper-medium-expert")["ours Latent mean"] == 3300.0
    local = _row(t2, "hopper-medium", "hopper-medium-local")
    assert (
        local["ours Latent mean"] == 700.0
        and local["ours Latent n"] == 1
        and math.isnan(local["ours Latent std"])
    )
    assert local["paper Latent"] == 1050.4
    # a row with no runs keeps the paper's numbers and no ours
    w = _row(t2, "walker2d-medium", "")
    assert w["paper Latent"] == 2047.0 and w["ours Latent n"] == 0
    assert len(t2) == 13 + 1  # the paper's 13 rows, hopper-medium twice
    # Table 4/5 rows: the maze run
    t4, t5 = pd.read_csv(out / "table4.csv"), pd.read_csv(out / "table5.csv")
    m = _row(t4, "maze2d-umaze", "maze2d-umaze")
    assert (
        m["ours Latent mean"] == 110.0
        and m["paper Latent"] == 102.6
        and m["ours Latent config"] == "mla=1, 20 steps"
    )
    assert _row(t5, "maze2d-umaze", "maze2d-umaze")["ours Latent mean"] == pytest.approx(
        norm("maze2d-umaze", 110)
    )
    assert len(t4) == 24
    # every broken run is listed with its reason, and none counted
    for name, why in [("failed", "failed: RuntimeError: boom"), ("diverged", "diverged"),
                      ("running", "unfinished"), ("pruned", "pruned"), ("crashed", "no summary.json"),
                      ("garbled", "summary.json unreadable")]:
        line = next(x for x in printed.splitlines() if x.strip().startswith("left out:") and f"/{name} " in x)
        assert why in line, line
    assert "not found:" in printed and "nowhere" in printed
    assert "number per run: final evaluation" in printed
    runs = pd.read_csv(out / "runs.csv")
    assert len(runs) == 15 and runs["included"].sum() == 9
    assert not any("collect_job" in p for p in runs["path"])
    md = (out / "table2.md").read_text()
    assert "1333.3 ± 152.8 (n=3; mla=2, 20 steps; " in md and "Number per run: final evaluation" in md
    tex = (out / "table2.tex").read_text()
    assert r"\begin{tabular}" in tex and r"$\pm$" in tex


def test_last_k_metric(runset, tmp_path, capsys):
    out = tmp_path / "out"
    main(["tables", str(runset), "--out", str(out), "--metric", "last-k"])
    assert "mean of the last eval.last_k (per run) evaluations" in capsys.readouterr().out
    r = _row(pd.read_csv(out / "table2.csv"), "hopper-medium", "hopper-medium")
    assert r["ours Latent mean"] == pytest.approx(np.mean([1100.0, 1300.0, 1100.0]))  # means of both evals
    main(["tables", str(runset), "--out", str(out), "--metric", "last-k", "--k", "1"])
    r = _row(pd.read_csv(out / "table2.csv"), "hopper-medium", "hopper-medium")
    assert r["ours Latent mean"] == pytest.approx(np.mean([1200.0, 1500.0, 1300.0]))


def test_best_configuration_is_picked_and_all_are_listed(tmp_path):
    root = tmp_path / "runs"
    for seed in (0, 1):
        write_run(root / f"a{seed}", "walker2d-medium", seed, [100.0 + seed], mla=0.5)
        write_run(root / f"b{seed}", "walker2d-medium", seed, [300.0 + seed], mla=3.0)
    out = tmp_path / "out"
    main(["tables", str(root), "--out", str(out)])
    r = _row(pd.read_csv(out / "table2.csv"), "walker2d-medium", "walker2d-medium")
    assert r["ours Latent mean"] == pytest.approx(300.5)
    assert r["ours Latent config"] == "mla=3, 10 steps" and r["ours Latent configs_seen"] == 2
    every = pd.read_csv(out / "table2_configs.csv")
    assert sorted(every["config"]) == ["mla=0.5, 10 steps", "mla=3, 10 steps"]
    assert every.set_index("config").loc["mla=0.5, 10 steps", "mean"] == pytest.approx(100.5)
    assert list(every.set_index("config")["shown"]) == [False, True] or sorted(every["shown"]) == [
        False,
        True,
    ]
    # --mla keeps only the chosen value
    main(["tables", str(root), "--out", str(out), "--mla", "0.5"])
    assert (
        _row(pd.read_csv(out / "table2.csv"), "walker2d-medium", "walker2d-medium")["ours Latent mean"]
        == 100.5
    )


def test_summary_without_eval_csv_falls_back_to_summary(tmp_path):
    path = write_run(tmp_path / "r", "hopper-random", 0, [10.0, 30.0])
    (path / "eval.csv").unlink()
    [run], _ = load_runs([tmp_path], Metric("final"))
    assert run.included and run.ret == 30.0
    [run], _ = load_runs([tmp_path], Metric("last_k"))
    assert run.ret == 20.0
    summary = json.loads((path / "summary.json").read_text())
    assert summary["last_k_return"] == 20.0  # the runner's own number agrees


def test_paper_row_names():
    assert paper_row("hopper-medium-expert-b") == "hopper-medium-expert(b)"
    assert paper_row("hopper-medium-expert") == "hopper-medium-expert(a)"
    assert paper_row("hopper_medium_expert-v2") == "hopper-medium-expert(a)"
    assert paper_row("walker2d-medium-replay-local") == "walker2d-medium-replay"
    assert paper_row("hopper-random-small") == "hopper-random"


def test_jobs_a_grid_sweep_asked_for_but_never_ran_are_listed(tmp_path, capsys):
    from analysis.runs import BASIC_SWEEPER, sweep_gaps

    root = tmp_path / "sweep"
    root.mkdir()
    # multirun.yaml as Hydra's BasicSweeper saves it: the sweep's params, then the command line's overrides
    # (which narrow dataset to two values and fix the seed list)
    (root / "multirun.yaml").write_text(yaml.safe_dump({"hydra": {
        "sweeper": {"_target_": BASIC_SWEEPER, "max_batch_size": None,
                    "params": {"dataset": "hopper-medium,walker2d-medium,halfcheetah-medium",
                               "max_latent_action": "mla0.5,mla2", "seed": "0,1,2"}},
        "overrides": {"task": ["+sweep=figure6", "dataset=hopper-medium,walker2d-medium", "seed=0,1"]}}}))
    done = [("hopper-medium", "mla0.5", 0), ("hopper-medium", "mla2", 0), ("hopper-medium", "mla0.5", 1),
            ("walker2d-medium", "mla2", 1)]
    for ds, mla, seed in done:
        run = write_run(root / ds / f"max_latent_action={mla}" / f"seed={seed}", ds, seed, [10.0, 20.0],
                        mla=float(mla[3:]))
        (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(
            ["+sweep=figure6", f"dataset={ds}", f"max_latent_action={mla}", f"seed={seed}"]))
    [gap] = sweep_gaps([tmp_path])
    assert gap.expected == 2 * 2 * 2 and not gap.note
    jobs = [dict(o.split("=", 1) for o in job) for job in gap.missing]
    assert all(j["+sweep"] == "figure6" for j in jobs)
    missing = {(j["dataset"], j["max_latent_action"], j["seed"]) for j in jobs}
    assert missing == {("hopper-medium", "mla2", "1"), ("walker2d-medium", "mla0.5", "0"),
                       ("walker2d-medium", "mla2", "0"), ("walker2d-medium", "mla0.5", "1")}
    assert main(["tables", str(root), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "missing: 4 of the 8 jobs of the sweep in" in out
    assert "    dataset=walker2d-medium max_latent_action=mla0.5 seed=0" in out
    # a search sweeper's multirun (no fixed grid) is not checked
    (root / "multirun.yaml").write_text(yaml.safe_dump({"hydra": {"sweeper": {"_target_": "plas.optuna"}}}))
    assert sweep_gaps([tmp_path]) == []
