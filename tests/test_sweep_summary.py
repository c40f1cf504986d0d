"""The per-multirun summary table and its views by configuration, on a tree of job directories written as runs
write them (composed configs, their settings digests, RunDirectory's summary.json): debug, short, real,
duplicated, other-data, Optuna and old identity-less runs of one dataset are never pooled, each
(configuration, seed) counts once and the table says so."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import pandas as pd
import pytest
import yaml
from omegaconf import OmegaConf

from plas.cli.sweep import main
from plas.config import compose, config_context, settings_digest
from plas.sweeps.cost import compute_cost
from plas.sweeps.summary import FAILED_DIR, best_per_dataset, grouped, overview, write_table
from plas.sweeps.summary import sweep_rows as collect
from plas.train.run_dir import RunDirectory

DATA, OTHER_DATA = "11501c2ae5339d90cfda60f44cf53adb", "0f0f0f0f0f0f0f0f0f0f0f0f0f0f0f0f"
REAL = ["dataset=hopper-medium"]
DEBUG = ["experiment=debug", "dataset=hopper-medium"]
SHORT = ["dataset=hopper-medium", "policy.steps=50"]


@functools.cache
def composed(overrides: tuple[str, ...]):
    return compose(list(overrides))


def job(
    tree: Path,
    name: str,
    overrides: list[str],
    seed: int,
    score: float | None,
    status: str = "completed",
    data: str = DATA,
) -> str:
    """A job directory as a run leaves it: Hydra's .hydra/config.yaml and overrides.yaml, and summary.json
    (RunDirectory's writer) with the composed config's settings digest. Returns the digest."""
    cfg = composed(tuple(overrides)).copy()
    cfg.seed = seed
    d = tree / name
    (d / ".hydra").mkdir(parents=True)
    OmegaConf.save(cfg, d / ".hydra" / "config.yaml")
    (d / ".hydra" / "overrides.yaml").write_text(
        yaml.safe_dump([*overrides, f"seed={seed}", "+sweep=figure6"])
    )
    digest = settings_digest(cfg)
    RunDirectory(d).write_summary(
        {
            "settings_digest": digest,
            "data_fingerprint": data,
            "cvae_key": "k",
            "dataset": str(cfg.dataset.name),
            "seed": seed,
            "max_latent_action": float(cfg.policy.max_latent_action),
            "epsilon": float(cfg.perturbation.epsilon),
            "status": status,
            "final_normalized_score": score,
            "last_k_normalized_score": score,
            "final_return": score,
            "cvae_reused": seed != 0,
            "policy_steps_done": int(cfg.policy.steps),
            "policy_steps": int(cfg.policy.steps),
            "wall_seconds": 1.0,
            "error": None,
        }
    )
    return digest


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    s = tmp_path_factory.mktemp("tree") / "sweeps"
    with config_context():
        for seed, (a, b, c, e) in enumerate([(10.0, 30.0, 50.0, 60.0), (20.0, 10.0, 52.0, 60.0),
                                             (30.0, 35.0, 54.0, 60.0)]):
            job(s, f"real/max_latent_action=mla0.5/seed={seed}", [*REAL, "max_latent_action=mla0.5"], seed, a)
            job(s, f"real/max_latent_action=mla1/seed={seed}", [*REAL, "max_latent_action=mla1"], seed, b)
            # the debug runs of the same sweep: 50 steps, tiny networks, their own (better!) scores
            job(
                s,
                f"debug/max_latent_action=mla0.5/seed={seed}",
                [*DEBUG, "max_latent_action=mla0.5"],
                seed,
                c,
            )
            job(s, f"debug/max_latent_action=mla1/seed={seed}", [*DEBUG, "max_latent_action=mla1"], seed, e)
        job(s, "short/max_latent_action=mla1/seed=0", [*SHORT, "max_latent_action=mla1"], 0, 99.0)
        # the same configuration and seed again (a copied or re-run directory), another score: counted once
        job(s, "rerun/max_latent_action=mla1/seed=0", [*REAL, "max_latent_action=mla1"], 0, 1000.0)
        # the same settings on other data: another configuration
        job(
            s,
            "otherdata/max_latent_action=mla1/seed=0",
            [*REAL, "max_latent_action=mla1"],
            0,
            5.0,
            data=OTHER_DATA,
        )
        # an Optuna trial with the real settings: one seed, a high score; it must not win a "best of"
        job(s, "optuna/trial-0000", [*REAL, "policy.max_latent_action=1.37"], 0, 80.0)
        job(
            s,
            "real/max_latent_action=mla2/seed=0",
            [*REAL, "max_latent_action=mla2"],
            0,
            None,
            status="running",
        )
    old = s / "old" / "max_latent_action=mla1" / "seed=0"  # made before runs recorded their identity
    old.mkdir(parents=True)
    (old / "summary.json").write_text(
        json.dumps(
            {
                "dataset": "hopper-medium",
                "seed": 0,
                "max_latent_action": 1.0,
                "epsilon": 0.0,
                "status": "completed",
                "final_normalized_score": 7.0,
                "policy_steps": 10,
            }
        )
    )
    (s / "real" / FAILED_DIR).mkdir()  # the record of a job refused before training, in its own sweep dir
    (s / "real" / FAILED_DIR / "x.json").write_text(
        json.dumps(
            {
                "job": "max_latent_action=mla3/seed=0",
                "status": "failed",
                "overrides": "policy.max_latent_action=-1",
                "error": "bad",
            }
        )
    )
    return s


def test_table_has_one_row_per_job_with_identity_status_and_score(tree):
    assert len(collect(tree)) == 19
    write_table(tree)
    df = pd.read_csv(tree / "summary.csv")
    assert len(df) == 19 and df["status"].value_counts().to_dict() == {
        "completed": 17,
        "running": 1,
        "failed": 1,
    }
    row = df[df["job"] == "real/max_latent_action=mla1/seed=2"].iloc[0]
    assert (
        row["final_normalized_score"] == 35.0
        and row["max_latent_action"] == 1.0
        and row["policy_steps"] == 500000
    )
    # the sweep selector left out
    assert row["overrides"] == "dataset=hopper-medium max_latent_action=mla1 seed=2"
    assert (
        row["data_fingerprint"] == DATA and len(row["settings_digest"]) == 16 and pd.isna(row["duplicate_of"])
    )
    dup = df[df["job"] == "rerun/max_latent_action=mla1/seed=0"].iloc[0]
    assert dup["duplicate_of"] == "real/max_latent_action=mla1/seed=0"
    assert dup["settings_digest"] == df[df["job"] == dup["duplicate_of"]].iloc[0]["settings_digest"]
    assert df[df["job"] == "real/max_latent_action=mla3/seed=0"].iloc[0]["status"] == "failed"
    assert pd.isna(df[df["job"] == "old/max_latent_action=mla1/seed=0"].iloc[0]["settings_digest"])
    md = (tree / "summary.md").read_text()
    assert "19 jobs: 17 completed, 1 failed, 1 running" in md and md.count("\n| ") == 20
    assert "7 configurations" in md and "duplicate: rerun/" in md and "not pooled: 1 completed runs" in md


def test_runs_are_pooled_only_within_a_configuration_each_seed_once(tree):
    write_table(tree)
    g = grouped(pd.read_csv(tree / "summary.csv"), ["dataset", "max_latent_action", "policy_steps"])
    assert len(g) == 7  # real x2, debug x2, short, other data, the Optuna trial; the old run is in none
    cell = g.set_index(["policy_steps", "max_latent_action", "data_fingerprint"])
    # not 4: the re-run counts once
    assert tuple(cell.loc[(500000, 1.0, DATA), ["mean", "seeds"]]) == (25.0, 3)
    assert tuple(cell.loc[(500000, 0.5, DATA), ["mean", "seeds"]]) == (20.0, 3)
    debug = g[(g["policy_steps"] == 50) & (g["seeds"] == 3)]
    assert sorted(debug["mean"]) == [52.0, 60.0]  # the debug runs: a configuration of their own
    assert g[g["policy_steps"] == 50]["seeds"].sum() == 7  # debug 3 + 3, short 1
    assert tuple(cell.loc[(500000, 1.0, OTHER_DATA), ["mean", "seeds"]]) == (5.0, 1)
    # 16 runs with identity, 1 duplicate
    assert g["settings_digest"].nunique() == 6 and g["seeds"].sum() == 15


def test_best_of_picks_among_configurations_with_the_most_seeds_per_family(tree):
    df = pd.DataFrame(collect(tree))
    best, left_out = best_per_dataset(df, "max_latent_action", tree)
    real = best[(best["seeds"] == 3) & (best["mean"] < 50)].iloc[0]
    # the real sweep's family: mla 1 (mean 25 over 3 seeds) beats 0.5; the Optuna trial (80, one seed) is left
    # out
    assert real["max_latent_action"] == 1.0 and real["mean"] == 25.0
    assert real["chosen"] == "best mean of 2 configurations with 3 seeds (1 with fewer seeds not considered)"
    # the debug family is its own row, never a candidate of the real one
    debug = best[(best["seeds"] == 3) & (best["mean"] >= 50)].iloc[0]
    assert debug["max_latent_action"] == 1.0 and debug["mean"] == 60.0 and debug["seeds"] == 3
    assert len(best) == 4  # real, debug, short (one configuration), the real settings on other data
    assert best["others"].nunique() == 3 and len(left_out) == 0
    # a run whose .hydra/config.yaml is not its own settings is left out, not guessed
    edited = tree / "short" / "max_latent_action=mla1" / "seed=0" / ".hydra" / "config.yaml"
    text = edited.read_text()
    try:
        edited.write_text(text.replace("steps: 50\n", "steps: 51\n"))
        best2, left_out2 = best_per_dataset(df, "max_latent_action", tree)
        assert list(left_out2["job"]) == ["short/max_latent_action=mla1/seed=0"] and len(best2) == 3
    finally:
        edited.write_text(text)


def test_overview_names_duplicates_and_runs_without_identity(tree):
    lines = overview(pd.DataFrame(collect(tree)))
    assert lines[1].startswith(
        "7 configurations (settings digest / data fingerprint) among 16 completed runs"
    )
    [dup] = [line for line in lines if line.startswith("duplicate:")]
    assert "rerun/max_latent_action=mla1/seed=0 is the same configuration" in dup
    assert "counted once, as real/max_latent_action=mla1/seed=0" in dup
    assert lines[-1].endswith("(made before runs recorded them): old/max_latent_action=mla1/seed=0")


def test_summary_command(tree, capsys):
    assert main(["summary", str(tree)]) == 0
    out = capsys.readouterr().out
    assert "19 jobs: 17 completed, 1 failed, 1 running" in out and "duplicate: rerun/" in out
    assert "one row per configuration" in out and "not pooled: 1 completed runs" in out
    table = out[out.index("one row per configuration"):out.index("table: ")].splitlines()[1:]
    assert len(table) == 8 and "seeds" in table[0]  # header + the 7 configurations
    assert main(["summary", str(tree), "--best", "max_latent_action"]) == 0
    out = capsys.readouterr().out
    assert "best mean of 2 configurations with 3 seeds (1 with fewer seeds not considered)" in out
    with pytest.raises(SystemExit) as e:
        main(["summary", str(tree.parent / "missing")])
    assert e.value.code == 2
    with pytest.raises(SystemExit):
        main(["summary", str(tree), "--by", "nonsense"])
    assert "no column 'nonsense'" in capsys.readouterr().err


def test_a_summary_table_that_cannot_be_written_is_one_line_and_leaves_no_temporary_file(tree, capsys):
    (tree / "summary.csv").unlink(missing_ok=True)
    (tree / "summary.csv").mkdir()  # a folder where the table goes
    with pytest.raises(SystemExit) as e:
        main(["summary", str(tree)])
    assert e.value.code == 2
    assert capsys.readouterr().err == (
        f"plas-sweep: error: cannot write the summary table: {tree / 'summary.csv'}: Is a directory\n"
    )
    assert not list(tree.glob(".summary.*.tmp")) and not list(tree.glob("*.tmp"))
    (tree / "summary.csv").rmdir()


@pytest.mark.parametrize("option", ["--steps", "--repeats", "--threads"])
def test_cost_refuses_a_count_below_one_in_one_line(option, capsys):
    with pytest.raises(SystemExit) as e:
        main(["cost", "figure6", "dataset=hopper-medium", "seed=0", option, "0"])
    assert (
        e.value.code == 2
        and capsys.readouterr().err == f"plas-sweep: error: {option} must be at least 1, got 0\n"
    )


@pytest.mark.slow
def test_compute_cost_counts_cvae_trainings_of_a_narrowed_figure6():
    c = compute_cost("figure6", ["dataset=hopper-medium,hopper-medium-replay", "seed=0"], steps=3, repeats=1)
    assert (c["jobs"], c["cvae_trainings_shared"], c["cvae_trainings_unshared"]) == (8, 2, 8)
    assert 0 < c["saved_fraction"] < 1 and c["cvae_hours_unshared"] > c["cvae_hours_shared"] > 0
