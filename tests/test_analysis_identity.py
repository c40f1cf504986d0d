"""Every analysis command keeps configurations apart: a tree mixing debug, short, real, duplicated,
Optuna-like and identity-less runs of one dataset (written by the runner's own Run.summary / RunDirectory, so
each setting change gives the runner's own settings digest) is never pooled, each (configuration, seed) counts
once, and the commands say so; "best of N" compares only configurations with the same number of seeds; the
decoder baseline shows as "BC (ours)" and as a reference line."""

from __future__ import annotations

import contextlib
import io
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_analysis_tables import write_run

from analysis.__main__ import main
from plas.data.scores import normalized_score

DS = "hopper-medium"
REAL = {0: 1500.0, 1: 1600.0, 2: 1700.0}   # final returns of the real run (3000 steps), mla 2
REAL_MLA05 = {0: 1000.0, 1: 1100.0, 2: 1200.0}
REAL_P = {0: 1800.0, 1: 1900.0, 2: 2000.0}  # Latent+P (epsilon 0.05), 3000 steps
SHORT = {0: 900.0, 1: 950.0, 2: 1000.0}     # 500 steps, mla 2: the same seeds as the real run
DEBUG = {0: 300.0, 1: 2500.0}               # 50 steps: two seeds, a lucky one
# Optuna-like: one seed each, different actor_lr; the first is lucky
TRIALS = [3000.0, 400.0, 500.0, 600.0, 700.0]


def _real(path: Path, seed: int, final: float, **kw) -> Path:
    return write_run(path, DS, seed, [final - 400, final - 200, final], every=1000, steps=3000,
                     baseline=200.0, behaviour=1200.0, **kw)


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("mixed")
    for seed, final in REAL.items():
        _real(root / "multirun" / "real" / f"mla2-{seed}", seed, final)
        _real(root / "multirun" / "real" / f"mla0.5-{seed}", seed, REAL_MLA05[seed], mla=0.5)
        _real(root / "multirun" / "real" / f"eps0.05-{seed}", seed, REAL_P[seed], eps=0.05)
        write_run(
            root / "multirun" / "short" / str(seed),
            DS,
            seed,
            [SHORT[seed] - 50, SHORT[seed]],
            every=250,
            steps=500,
            baseline=100.0,
        )
    for seed, final in DEBUG.items():
        write_run(root / "multirun" / "debug" / str(seed), DS, seed, [final - 10, final], every=25, steps=50,
                  baseline=100.0)
    for i, final in enumerate(TRIALS):
        _real(root / "optuna" / "study" / f"trial_{i}", 0, final, actor_lr=1e-4 * (i + 2))
    # the same run found twice
    shutil.copytree(root / "multirun" / "real" / "mla2-0", root / "rerun" / "mla2-0")
    write_run(root / "old" / "0", DS, 0, [5000.0], identity=False)  # before runs recorded their identity
    return root


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def outputs(tree, tmp_path_factory) -> dict[str, tuple[Path, str]]:
    """Every command once over the whole tree: {command: (its --out folder, what it printed)}."""
    done = {}
    for command in ("tables", "sensitivity", "ablation", "curves", "aggregate"):
        out = tmp_path_factory.mktemp("out") / command
        extra = ["--reps", "100"] if command == "aggregate" else []
        code, printed, err = _run([command, str(tree), "--out", str(out), "--dpi", "60", *extra])
        assert code == 0, err
        done[command] = (out, printed)
    return done


def score(returns) -> list[float]:
    return [normalized_score(DS, r) for r in returns]


@pytest.mark.parametrize("command", ["tables", "sensitivity", "ablation", "curves", "aggregate"])
def test_every_command_counts_each_configuration_and_seed_once_and_says_so(outputs, command):
    out, printed = outputs[command]
    # 9 real + 3 short + 2 debug + 5 trials + the copy + the old run; the copy and the old one are left out
    configs = 3 + 1 + 1 + 5
    assert f"21 run directories found, 19 used in {configs} configurations" in printed
    dup = [line for line in printed.splitlines() if "left out:" in line and "duplicate of" in line]
    assert len(dup) == 1 and "seed 0" in dup[0] and "counted once" in dup[0]
    assert "duplicates: 1 run directories repeat a (configuration, seed) already counted" in printed
    old = next(line for line in printed.splitlines() if "left out:" in line and "/old/0" in line)
    assert "no settings_digest / data_fingerprint" in old and "never pooled" in old
    runs = pd.read_csv(out / "runs.csv")
    assert runs.included.sum() == 19 and runs.duplicate_of.notna().sum() == 1
    per = pd.read_csv(out / "configurations.csv")
    assert len(per) == configs and per.n.max() == 3  # the duplicate did not make a 4th seed
    assert sorted(per.n) == [1] * 5 + [2] + [3] * 4


def test_tables_best_of_compares_equal_seed_counts_and_names_the_choice(outputs):
    out, _ = outputs["tables"]
    t2 = pd.read_csv(out / "table2.csv")
    row = t2[(t2.dataset == DS) & (t2.data == DS)].iloc[0]
    # the lucky one-seed trial (3000) and the lucky debug seed (2500) are not compared with the 3-seed ones
    assert row["ours Latent mean"] == pytest.approx(np.mean(list(REAL.values())))
    assert row["ours Latent n"] == 3 and row["ours Latent candidates"] == 3  # real mla 2, real mla 0.5, short
    assert row["ours Latent config"] == "mla=2, 3000 steps"
    assert row["ours Latent+P mean"] == pytest.approx(np.mean(list(REAL_P.values())))
    md = (out / "table2.md").read_text()
    cell = next(line for line in md.splitlines() if line.startswith(f"| {DS} "))
    digest = row["ours Latent configuration"][:8]
    assert f"1600.0 ± 100.0 (n=3; mla=2, 3000 steps; {digest}/" in cell
    assert "best of 3 with 3 seeds; 6 with fewer seeds not compared" in cell
    every = pd.read_csv(out / "table2_configs.csv")
    latent = every[(every.dataset == DS) & (every.setting == "Latent")]
    assert len(latent) == 3 + 1 + 5 and latent.shown.sum() == 1
    assert sorted(latent.n) == [1] * 5 + [2, 3, 3, 3]
    assert latent.set_index("config").loc["mla=2, 50 steps", "mean"] == pytest.approx(
        np.mean(list(DEBUG.values()))
    )


def test_tables_show_bc_ours_and_the_data_behaviour(outputs):
    out, _ = outputs["tables"]
    t3 = pd.read_csv(out / "table3.csv")
    row = t3[(t3.dataset == DS) & (t3.data == DS)].iloc[0]
    bc = score([200.0 + s for s in REAL])  # the Latent cell's configuration: its runs' decoder baselines
    assert row["ours BC mean"] == pytest.approx(np.mean(bc)) and row["ours BC n"] == 3
    assert row["data behaviour"] == pytest.approx(normalized_score(DS, 1200.0))
    md = (out / "table3.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| dataset"))
    assert "| BC (ours) " in header and "| behaviour (data) " in header
    cell = next(line for line in md.splitlines() if line.startswith(f"| {DS} "))
    assert f"| {np.mean(bc):.1f} ± {np.std(bc, ddof=1):.1f} (n=3) |" in cell
    assert f"| {normalized_score(DS, 1200.0):.1f} " in cell
    t4 = (out / "table4.md").read_text().splitlines()
    head = next(line for line in t4 if line.startswith("| dataset")).split("|")
    assert [h.strip() for h in head].index("BC (ours)") == [h.strip() for h in head].index("BC") + 1


def test_sensitivity_and_ablation_keep_families_apart(outputs):
    out, printed = outputs["sensitivity"]
    f6 = pd.read_csv(out / "figure6.csv")
    at2 = f6[(f6.max_latent_action == 2.0) & (f6.epsilon == 0.0)]
    assert len(at2) == 1 + 1 + 1 + 5 and at2.n.max() == 3  # real, short, debug, each trial: never one mean
    real = at2[np.isclose(at2["mean"], np.mean(score(REAL.values())))]
    assert len(real) == 1 and int(real.n.iloc[0]) == 3
    # real mla 0.5 and mla 2 are one family (one line); short and debug are others
    real_family = f6[f6.configuration == real.configuration.iloc[0]].family.iloc[0]
    assert set(f6[f6.family == real_family].max_latent_action) == {0.5, 2.0}
    assert {"500 steps", "50 steps"} <= set(f6.family_name)
    f7 = pd.read_csv(outputs["ablation"][0] / "figure7.csv")
    line = f7[(f7.family == real_family) & (f7.max_latent_action == 2.0)]
    assert sorted(line.epsilon) == [0.0, 0.05] and list(line.n) == [3, 3]  # Latent and Latent+P on one line


@pytest.mark.parametrize(
    "command,name", [("sensitivity", "figure6"), ("ablation", "figure7"), ("curves", "curves")]
)
def test_figures_for_an_appendix(outputs, command, name):
    out, _ = outputs[command]
    for fmt in ("png", "pdf", "svg"):
        assert (out / f"{name}.{fmt}").stat().st_size > 1000
    svg = (out / f"{name}.svg").read_text()  # SVG text stays text: the labels can be read back
    assert "Figure" not in svg
    assert "BC (ours): decoder at z = 0, mean over seeds" in svg and "behaviour of the data" in svg
    assert "sd over 1-3 seeds" in svg
    if name == "figure6":
        assert "max latent action" in svg
    if name == "figure7":
        assert "max perturbation $\\epsilon$" in svg and "ε" in svg  # the paper's symbol, drawn as the glyph
    caption = (out / f"{name}_caption.txt").read_text()
    assert "BC (ours)" in caption and "sd" in caption
    png = (out / f"{name}.png").read_bytes()
    width = int.from_bytes(png[16:20], "big")
    assert width < 600  # --dpi 60: a 6.9-inch figure is at most ~420 pixels wide plus its legend


def test_curves_mean_over_one_configuration(outputs):
    out, _ = outputs["curves"]
    mean = pd.read_csv(out / "curves_mean.csv")
    final = mean[mean.step == 3000]
    assert final.n.max() == 3
    real = final[np.isclose(final["mean"], np.mean(score(REAL.values())))]
    assert len(real) == 1 and int(real.n.iloc[0]) == 3
    assert len(mean[mean.step == 50]) == 1 and int(mean[mean.step == 50].n.iloc[0]) == 2  # debug alone


def test_aggregate_uses_the_tables_choice(outputs):
    out, _ = outputs["aggregate"]
    a = pd.read_csv(out / "aggregate.csv")
    assert (a.runs_per_task == 3).all() and (a.tasks == 1).all()
    md = (out / "aggregate.md").read_text()
    assert "hopper-medium Latent: " in md and "(3 seeds)" in md
    iqm = a[(a.metric == "IQM") & (a.setting == "Latent")].estimate.iloc[0]
    assert iqm * 100 == pytest.approx(np.mean(score(REAL.values())), abs=0.5)


def test_config_option_keeps_one_configuration(tree, outputs, tmp_path):
    t2 = pd.read_csv(outputs["tables"][0] / "table2.csv")
    digest = t2[(t2.dataset == DS) & (t2.data == DS)]["ours Latent configuration"].iloc[0][:8]
    code, printed, _ = _run(["tables", str(tree), "--out", str(tmp_path / "one"), "--config", digest])
    assert code == 0 and "used in 1 configurations" in printed
    row = pd.read_csv(tmp_path / "one" / "table2.csv")
    assert row[row.data == DS]["ours Latent n"].iloc[0] == 3
