"""The per-multirun summary table and its aggregations, on fixed job directories written by the test."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from plas.cli.sweep import main
from plas.sweeps.cost import compute_cost
from plas.sweeps.summary import FAILED_DIR, best_per_dataset, grouped, write_table
from plas.sweeps.summary import sweep_rows as collect


def job(sweep: Path, dataset: str, mla: float, seed: int, score: float | None, status: str = "completed") -> None:
    d = sweep / dataset / f"max_latent_action=mla{mla:g}" / f"seed={seed}"
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "overrides.yaml").write_text(
        f"- dataset={dataset}\n- max_latent_action=mla{mla:g}\n- seed={seed}\n- +sweep=tables4-5\n")
    (d / "summary.json").write_text(json.dumps({
        "dataset": dataset, "seed": seed, "max_latent_action": mla, "epsilon": 0.0, "status": status,
        "final_normalized_score": score, "last_k_normalized_score": score, "final_return": score,
        "cvae_reused": seed != 0, "policy_steps_done": 10, "policy_steps": 10, "wall_seconds": 1.0, "error": None}))


@pytest.fixture
def sweep(tmp_path):
    s = tmp_path / "sweep"
    for seed, (a, b) in enumerate([(10.0, 30.0), (20.0, 10.0), (30.0, 35.0)]):
        job(s, "pen-human", 0.5, seed, a)  # mean 20
        job(s, "pen-human", 1.0, seed, b)  # mean 25 (best)
    job(s, "door-human", 0.5, 0, 4.0)
    job(s, "door-human", 1.0, 0, 2.0)
    job(s, "door-human", 1.0, 1, None, status="running")  # killed: in the table, not in the means
    (s / FAILED_DIR).mkdir()
    (s / FAILED_DIR / "x.json").write_text(json.dumps({"job": "door-human/x", "status": "failed",
                                                       "overrides": "policy.max_latent_action=-1", "error": "bad"}))
    return s


def test_table_has_one_row_per_job_with_settings_status_and_score(sweep):
    rows = collect(sweep)
    assert len(rows) == 10
    write_table(sweep)
    df = pd.read_csv(sweep / "summary.csv")
    assert len(df) == 10 and df["status"].value_counts().to_dict() == {"completed": 8, "running": 1, "failed": 1}
    row = df[df["job"] == "pen-human/max_latent_action=mla1/seed=2"].iloc[0]
    assert row["final_normalized_score"] == 35.0 and row["max_latent_action"] == 1.0
    assert row["overrides"] == "dataset=pen-human max_latent_action=mla1 seed=2"  # the sweep selector left out
    md = (sweep / "summary.md").read_text()
    assert "10 jobs: 8 completed, 1 failed, 1 running" in md and md.count("\n| ") == 11


def test_means_over_seeds_and_the_best_max_latent_action_per_dataset(sweep):
    write_table(sweep)
    df = pd.read_csv(sweep / "summary.csv")
    g = grouped(df, ["dataset", "max_latent_action"])
    pen = g[g["dataset"] == "pen-human"].set_index("max_latent_action")
    assert pen.loc[0.5, "mean"] == pytest.approx(20.0) and pen.loc[1.0, "mean"] == pytest.approx(25.0)
    assert pen.loc[1.0, "count"] == 3
    best = best_per_dataset(df, "max_latent_action").set_index("dataset")
    assert best.loc["pen-human", "max_latent_action"] == 1.0 and best.loc["pen-human", "mean"] == pytest.approx(25)
    assert best.loc["door-human", "max_latent_action"] == 0.5  # the running job's missing score is not a 0


def test_summary_command(sweep, capsys):
    assert main(["summary", str(sweep), "--best", "max_latent_action"]) == 0
    out = capsys.readouterr().out
    assert "10 jobs: 8 completed, 1 failed, 1 running" in out and "pen-human" in out
    assert main(["summary", str(sweep.parent / "missing")]) == 2


@pytest.mark.slow
def test_compute_cost_counts_cvae_trainings_of_a_narrowed_figure6():
    c = compute_cost("figure6", ["dataset=hopper-medium,hopper-medium-replay", "seed=0"], steps=3, repeats=1)
    assert (c["jobs"], c["cvae_trainings_shared"], c["cvae_trainings_unshared"]) == (8, 2, 8)
    assert 0 < c["saved_fraction"] < 1 and c["cvae_hours_unshared"] > c["cvae_hours_shared"] > 0
