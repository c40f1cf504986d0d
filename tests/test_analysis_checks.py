"""A run's numbers come from its summary.json, and an eval.csv that disagrees with it, holds non-finite or
non-numeric values, or out-of-order or repeated steps is rejected by name on the `left out:` line: a garbage
row never becomes a result. Commands with no usable run exit 2 with one line; no file of an earlier invocation
is left beside new results."""

from __future__ import annotations

import contextlib
import io
import json

import pandas as pd
import pytest
from test_analysis_tables import write_run

from analysis.__main__ import main
from analysis.evals import BadEvals, checked_evals
from analysis.runs import Metric, load_runs
from plas.files import read_json, write_json
from plas.train.run_dir import evals_sha256

HEADER = "step,return_mean,return_std,normalized_score,episodes,wall_seconds\n"


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _edit(path, change):
    f = path / "eval.csv"
    f.write_text(change(f.read_text()))


# (what is done to a good eval.csv, the reason the run is left out with)
BROKEN = {
    "garbage row": (
        lambda t: t + "99999,1e308,1e308,5e307,2,9.0\n",
        "step 99999 is beyond the run's policy_steps_done",
    ),
    "garbage inside": (lambda t: t.replace("\n20,1100.0,", "\n15,1e308,"), "disagrees with summary.json"),
    "nan": (lambda t: t.replace("1200.0", "nan", 1), "non-finite return_mean"),
    "inf std": (lambda t: t.replace(",1.0,", ",inf,", 1), "non-finite return_std"),
    "text": (lambda t: t.replace("1200.0", "abc", 1), "'return_mean' is not a number ('abc')"),
    "out of order": (lambda t: HEADER + "".join(reversed(t.splitlines(True)[1:])), "steps out of order"),
    "repeated step": (lambda t: t.replace("\n20,", "\n10,"), "step 10 appears twice"),
    "edited final": (
        lambda t: t.replace("1200.0", "1300.0"),
        "final_return 1200 in the summary, 1300 from eval.csv",
    ),
    "row dropped": (
        lambda t: "".join(t.splitlines(True)[:-1]),
        "final_return 1200 in the summary, 1100 from",
    ),
    "half a step": (lambda t: t.replace("\n20,", "\n20.5,"), "step 20.5 is not a positive whole number"),
    "no columns": (lambda t: "a,b\n1,2\n", "has no 'step' and 'return_mean' columns"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_a_broken_eval_csv_is_left_out_by_name(tmp_path, case):
    change, why = BROKEN[case]
    write_run(tmp_path / "runs" / "good", "hopper-medium", 0, [1000.0, 1100.0, 1200.0], last_k=2)
    bad = write_run(tmp_path / "runs" / "bad", "hopper-medium", 1, [1000.0, 1100.0, 1200.0], last_k=2)
    _edit(bad, change)
    code, printed, _ = _run(["tables", str(tmp_path / "runs"), "--out", str(tmp_path / "out")])
    assert code == 0
    line = next(x for x in printed.splitlines() if x.strip().startswith("left out:") and "/bad " in x)
    assert why in line, line
    assert "seed 1" in line and "/good " not in printed
    t2 = pd.read_csv(tmp_path / "out" / "table2.csv")
    row = t2[t2.data == "hopper-medium"].iloc[0]
    assert row["ours Latent n"] == 1 and row["ours Latent mean"] == 1200.0  # the good run alone
    assert "e+30" not in (tmp_path / "out" / "table2.md").read_text()


def test_numbers_come_from_the_summary(tmp_path):
    path = write_run(tmp_path / "r", "hopper-medium", 0, [1000.0, 1100.0, 1200.0], last_k=2)
    [run], _ = load_runs([tmp_path], Metric("final"))
    assert run.included and run.ret == 1200.0
    [run], _ = load_runs([tmp_path], Metric("last_k"))
    assert run.ret == 1150.0  # the summary's last_k_return
    [run], _ = load_runs([tmp_path], Metric("last_k", 3))  # another k: from the checked eval.csv
    assert run.ret == 1100.0
    (path / "eval.csv").unlink()
    [run], _ = load_runs([tmp_path], Metric("last_k", 3))
    assert not run.included and "--k 3 needs the run's eval.csv" in run.reason
    # a summary whose own final number is not finite (JSON allows NaN) is rejected too
    summary = read_json(path / "summary.json")
    write_json({**summary, "final_return": float("inf")}, path / "summary.json")  # (with its checksum)
    [run], _ = load_runs([tmp_path], Metric("final"))
    assert not run.included and "non-finite" in run.reason
    # and one changed by hand fails its checksum
    (path / "summary.json").write_text(json.dumps({**summary, "final_return": 1300.0, "sha256": "0" * 64}))
    [run], _ = load_runs([tmp_path], Metric("final"))
    assert not run.included and "checksum" in run.reason


def test_checked_evals_directly(tmp_path):
    path = write_run(tmp_path / "r", "walker2d-random", 0, [10.0, 30.0])
    summary = json.loads((path / "summary.json").read_text())
    df = checked_evals(path, summary)
    assert list(df.step) == [10, 20] and list(df.return_mean) == [10.0, 30.0]
    with pytest.raises(BadEvals, match="last_k_return"):
        checked_evals(path, {**summary, "last_k_return": 21.0})
    with pytest.raises(BadEvals, match="final_return: not a number"):
        checked_evals(path, {**summary, "final_return": "30"})
    assert checked_evals(tmp_path / "nowhere", summary) is None


@pytest.mark.parametrize("command", ["tables", "sensitivity", "ablation", "curves", "aggregate"])
def test_no_usable_run_exits_2_with_one_line(tmp_path, command):
    write_run(tmp_path / "runs" / "failed", "hopper-medium", 0, [1.0], status="failed", error="boom")
    write_run(tmp_path / "runs" / "old", "hopper-medium", 1, [1.0], identity=False)
    out = tmp_path / "out"
    out.mkdir()
    (out / "runs.csv").write_text("an earlier invocation's\n")
    code, printed, err = _run([command, str(tmp_path / "runs"), "--out", str(out)])
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith(f"analysis {command}: error: no usable run in ")
    assert "2 run directories found, 0 used" in printed
    assert (out / "runs.csv").read_text() == "an earlier invocation's\n"  # a failed command changes nothing
    assert not list(tmp_path.glob(".out-new-*"))


def test_aggregate_without_both_settings_exits_2(tmp_path):
    write_run(tmp_path / "runs" / "a", "hopper-medium", 0, [1000.0])
    code, _, err = _run(["aggregate", str(tmp_path / "runs"), "--out", str(tmp_path / "out")])
    assert code == 2 and "no task has counted runs of both Latent and Latent+P" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "out").exists()


def test_no_stale_file_is_left_beside_new_results(tmp_path):
    runs = tmp_path / "runs"
    for seed in (0, 1):
        write_run(runs / f"a{seed}", "hopper-medium", seed, [1000.0 + seed])
        write_run(runs / f"b{seed}", "walker2d-random", seed, [50.0 + seed])
    out = tmp_path / "out"
    assert _run(["sensitivity", str(runs), "--out", str(out), "--dpi", "40"])[0] == 0
    first = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {
        "figure6.png",
        "figure6.pdf",
        "figure6.svg",
        "figure6.csv",
        "figure6_runs.csv",
        "figure6_caption.txt",
        "runs.csv",
        "configurations.csv",
    } <= set(first)
    # what an earlier invocation (say, of an older version) left, and a file of the user's own
    (out / "figure6.eps").write_text("old")
    (out / "figure6_old_panel.png").write_text("old")
    (out / "notes.txt").write_text("mine")
    assert (
        _run(["sensitivity", str(runs), "--out", str(out), "--dpi", "40", "--dataset", "walker2d-random"])[0]
        == 0
    )
    now = {p.name for p in out.iterdir()}
    assert "figure6.eps" not in now and "figure6_old_panel.png" not in now and "notes.txt" in now
    assert (out / "figure6.csv").read_bytes() != first["figure6.csv"]
    assert set(pd.read_csv(out / "figure6.csv").dataset) == {"walker2d-random"}
    assert not list(tmp_path.glob(".out-new-*"))
    # tables into the same folder leave sensitivity's figures alone (each command owns its names)
    assert _run(["tables", str(runs), "--out", str(out)])[0] == 0
    assert (out / "figure6.png").is_file() and (out / "table2.md").is_file()


def test_dpi_and_formats(tmp_path):
    runs = tmp_path / "runs"
    write_run(runs / "a", "hopper-medium", 0, [1000.0, 1100.0])
    widths = {}
    for dpi in (40, 120):
        out = tmp_path / f"out{dpi}"
        assert _run(["curves", str(runs), "--out", str(out), "--dpi", str(dpi)])[0] == 0
        widths[dpi] = int.from_bytes((out / "curves.png").read_bytes()[16:20], "big")
        assert (out / "curves.pdf").read_bytes()[:4] == b"%PDF" and b"<svg" in (
            out / "curves.svg"
        ).read_bytes()
    assert widths[120] == pytest.approx(3 * widths[40], rel=0.1)
    code, _, err = _run(["curves", str(runs), "--out", str(tmp_path / "x"), "--dpi", "0"])
    assert code == 2 and "'--dpi'" in err


def test_an_edited_row_that_agrees_with_the_summary_is_found_by_the_recorded_digest(tmp_path):
    """The row checks catch an edited last row; a plausible edit further up is caught by eval_csv_sha256,
    which a finished run records (a run without it, written before plas recorded it, is checked row by row
    only)."""
    path = write_run(tmp_path / "runs" / "r", "hopper-medium", 0, [1000.0, 1100.0, 1200.0, 1300.0], last_k=2)
    summary = read_json(path / "summary.json")  # (written by the runner's own summary())
    assert summary["eval_csv_sha256"] == evals_sha256(path / "eval.csv")
    [run], _ = load_runs([tmp_path / "runs"], Metric("final"))
    assert run.included
    _edit(path, lambda t: t.replace("\n10,1000.0,", "\n10,1050.0,"))
    [run], _ = load_runs([tmp_path / "runs"], Metric("final"))
    assert not run.included and run.reason.endswith(
        "eval.csv was changed after the run wrote it (its sha256 is not the one summary.json records)"
    ), run.reason
    del summary["eval_csv_sha256"]  # no digest recorded: the edit, agreeing with the summary, passes
    write_json(summary, path / "summary.json")
    [run], _ = load_runs([tmp_path / "runs"], Metric("final"))
    assert run.included
