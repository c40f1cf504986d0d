"""Every `python -m analysis` command writes its files on a tiny input; and the real `plas` app's output
directories are read as the synthetic ones are (slow)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import scipy.stats
from conftest import PLAS
from test_analysis_tables import write_run

from analysis.__main__ import main
from plas.data.scores import normalized_score, reference_scores

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def tiny(tmp_path):
    root = tmp_path / "multirun"
    for ds in ("hopper-medium", "walker2d-random"):
        for seed in (0, 1):
            for mla in (0.5, 2.0):
                write_run(
                    root / f"{ds}-mla{mla}-{seed}",
                    ds,
                    seed,
                    [800 + 100 * seed + 50 * mla, 1000 + 10 * seed],
                    mla=mla,
                )
            for eps in (0.05, 0.2):
                write_run(
                    root / f"{ds}-eps{eps}-{seed}", ds, seed, [900.0 + seed, 1100 + 200 * eps + seed], eps=eps
                )
    write_run(root / "failed", "hopper-medium", 5, [1.0], status="failed", error="x")
    return root


def _png(path):
    assert path.is_file() and path.read_bytes()[:8] == PNG and path.stat().st_size > 5000, path


@pytest.mark.parametrize("command,files", [
    ("tables", ["table2.md", "table2.csv", "table2.tex", "table3.md", "table4.csv", "table5.tex",
                "paper_consistency.md", "runs.csv"]),
    ("sensitivity", ["figure6.png", "figure6.csv", "figure6_runs.csv"]),
    ("ablation", ["figure7.png", "figure7.csv"]),
    ("curves", ["curves.png", "curves.csv", "curves_mean.csv"]),
    ("aggregate", ["aggregate.md", "aggregate.csv", "aggregate.tex", "aggregate.png"]),
])
def test_command_writes_its_files(tiny, tmp_path, command, files, capsys):
    out = tmp_path / command
    extra = ["--reps", "200"] if command == "aggregate" else []
    assert main([command, str(tiny), "--out", str(out), *extra]) == 0
    printed = capsys.readouterr().out
    assert "17 run directories found, 16 used" in printed and "left out:" in printed
    for f in files:
        p = out / f
        if f.endswith(".png"):
            _png(p)
        else:
            assert p.is_file() and p.stat().st_size > 0, p


def test_figure_data(tiny, tmp_path):
    main(["sensitivity", str(tiny), "--out", str(tmp_path), "--epsilon", "0"])
    d = pd.read_csv(tmp_path / "figure6.csv")
    hm = d[d.dataset == "hopper-medium"].set_index("max_latent_action")
    assert list(hm["n"]) == [2, 2]
    # finals 1000, 1010
    assert hm.loc[0.5, "mean"] == pytest.approx(normalized_score("hopper-medium", 1005.0))
    main(["ablation", str(tiny), "--out", str(tmp_path), "--mla", "2"])
    d = pd.read_csv(tmp_path / "figure7.csv")
    hm = d[d.dataset == "hopper-medium"].set_index("epsilon")
    assert sorted(hm.index) == [0.0, 0.05, 0.2]
    lo, hi = reference_scores("hopper-medium")
    assert hm.loc[0.2, "mean"] == pytest.approx(normalized_score("hopper-medium", 1140.5))
    assert hm.loc[0.2, "std"] == pytest.approx(100 * 0.5 ** 0.5 / (hi - lo))  # finals 1140, 1141


def test_aggregate_numbers(tiny, tmp_path):
    main(["aggregate", str(tiny), "--out", str(tmp_path), "--reps", "300"])
    a = pd.read_csv(tmp_path / "aggregate.csv").set_index(["metric", "setting"])
    # Latent+P (best: eps 0.2, finals 1140/1141) beats Latent (best mla, finals 1000/1010) in every pair
    assert a.loc[("P(Latent+P > Latent)", "Latent+P,Latent"), "estimate"] == 1.0
    iqm = a.loc[("IQM", "Latent"), ["estimate", "ci_low", "ci_high"]]
    assert iqm["ci_low"] <= iqm["estimate"] <= iqm["ci_high"]
    # IQM by hand: the trimmed mean (25% each side) of all 4 normalised finals (best mla: 0.5 on both tasks)
    finals = [
        normalized_score(ds, r) / 100 for ds in ("hopper-medium", "walker2d-random") for r in (1000, 1010)
    ]
    assert iqm["estimate"] == pytest.approx(scipy.stats.trim_mean(finals, 0.25))
    gap = a.loc[("optimality gap", "Latent"), "estimate"]
    assert gap == pytest.approx(np.mean([max(1 - f, 0) for f in finals]))
    assert a["tasks"].iloc[0] == 2 and a["runs_per_task"].iloc[0] == 2


def test_mmd_command(tmp_path, capsys):
    out = tmp_path / "mmd"
    assert main(["mmd", "--out", str(out), "--repeats", "100", "--points", "31", "--sigmas", "1,20"]) == 0
    df = pd.read_csv(out / "mmd.csv")
    assert list(df.columns) == ["figure", "kernel", "sigma", "x", "mmd"]
    assert len(df) == 2 * 2 * 2 * 31 and set(df.sigma) == {1.0, 20.0}
    _png(out / "figure8.png")
    _png(out / "figure9.png")
    assert "10 samples per distribution, 100 repeats" in capsys.readouterr().out
    assert main(["mmd", "--out", str(out), "--samples", "0"]) == 2


def test_bad_options_are_one_line_errors(tiny, tmp_path, capsys):
    assert main(["aggregate", str(tiny), "--out", str(tmp_path), "--confidence", "1.5"]) == 2
    assert main(["tables", str(tiny), "--out", str(tmp_path), "--metric", "last-k", "--k", "0"]) == 2
    assert main(["tables", str(tiny), "--out", str(tmp_path), "--k", "3"]) == 2
    err = capsys.readouterr().err
    assert "'--confidence'" in err and "'--k' must be >= 1" in err and "needs '--metric last-k'" in err
    with pytest.raises(SystemExit):
        main(["mmd", "--sigmas", "a,b"])
    capsys.readouterr()
    for bad in (
        ["--sigmas", "0"],
        ["--sigmas", "nan"],
        ["--sigmas", "1,-1"],
        ["--sigmas", "inf"],
        ["--points", "0"],
        ["--points", "1"],
        ["--points", "100000000000"],
    ):
        assert main(["mmd", "--out", str(tmp_path / "mmd"), *bad]) == 2, bad
    err = capsys.readouterr().err.splitlines()
    assert err == 4 * [
        "analysis mmd: error: setting '--sigmas' must be finite numbers > 0 (BEAR's kernel width)"
    ] + 3 * ["analysis mmd: error: setting '--points' must be between 2 and 10000"]
    assert not (tmp_path / "mmd").exists()


def test_an_output_folder_that_is_a_file_or_under_one_is_one_line_before_any_work(tiny, tmp_path, capsys,
                                                                                 monkeypatch):
    (tmp_path / "afile").write_text("mine")
    monkeypatch.setattr("analysis.__main__._from_runs", lambda *a: pytest.fail("the work ran"))
    for out in (tmp_path / "afile", tmp_path / "afile" / "sub"):
        assert main(["tables", str(tiny), "--out", str(out)]) == 2
        assert capsys.readouterr().err == (f"analysis tables: error: cannot write to '{out}': "
                                           f"'{tmp_path / 'afile'}' is a file, not a folder\n")
    assert (tmp_path / "afile").read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == [
        "afile", "multirun"]


def test_nothing_usable_is_one_line_and_exit_2(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    for command in ("tables", "sensitivity", "ablation", "curves", "aggregate"):
        out = tmp_path / command
        assert main([command, str(tmp_path / "empty"), str(tmp_path / "absent"), "--out", str(out)]) == 2
        assert not out.exists()  # nothing written, not even an empty folder
    captured = capsys.readouterr()
    assert "0 run directories found" in captured.out and "not found:" in captured.out
    errors = captured.err.splitlines()
    assert len(errors) == 5 and all(": error: no usable run in " in e for e in errors)
    assert not list(tmp_path.glob(".*-new-*"))  # no staging folder left behind


@pytest.mark.slow
def test_real_plas_runs(tmp_path, plas_env):
    """Two real tiny runs (Latent and Latent+P) through the app, then every command on them."""
    sweep = tmp_path / "multirun"
    subprocess.run(
        PLAS
        + [
            "-m",
            "experiment=debug",
            "dataset=quickstart",
            "perturbation.epsilon=0,0.05",
            f"hydra.sweep.dir={sweep}",
        ],
        env=plas_env,
        check=True,
        capture_output=True,
        timeout=600,
    )
    out = tmp_path / "out"
    for command in ("tables", "curves", "ablation", "aggregate"):
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "analysis",
                command,
                str(sweep),
                "--out",
                str(out / command),
                "--reps",
                "100",
            ]
            if command == "aggregate"
            else [sys.executable, "-m", "analysis", command, str(sweep), "--out", str(out / command)],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=tmp_path,
        )
        assert r.returncode == 0, r.stderr
        assert "2 run directories found, 2 used" in r.stdout
    runs = pd.read_csv(out / "tables" / "runs.csv")
    assert sorted(runs.epsilon) == [0.0, 0.05] and runs.included.all()
    t3 = pd.read_csv(out / "tables" / "table3.csv")
    [row] = [r for _, r in t3.iterrows() if r["data"] == runs.dataset[0]]  # quickstart's dataset, one line
    assert row["ours Latent n"] == 1 and row["ours Latent+P n"] == 1
    assert row["ours Latent mean"] == pytest.approx(runs.set_index("epsilon").loc[0.0, "normalized_score"])
