"""The reproduction study's committed tables are what `python -m analysis` makes from its committed runs."""

import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
STUDY = REPO / "docs" / "reproduction"


def test_committed_tables_are_rebuilt_exactly_from_the_committed_runs(tmp_path):
    proc = subprocess.run(["bash", str(STUDY / "analyse.sh"), str(tmp_path), "tables"], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for part in ("tables", "tables-last-k"):
        committed = sorted(p.name for p in (STUDY / "analysis" / part).iterdir())
        assert committed == sorted(p.name for p in (tmp_path / part).iterdir())
        for name in committed:
            assert (tmp_path / part / name).read_bytes() == (STUDY / "analysis" / part / name).read_bytes(), (
                name
            )
    rows = (STUDY / "analysis" / "tables" / "table3.md").read_text()
    # every dataset with committed runs has its row: medium-replay (Figure 6) and each table part's
    tables = sorted(p.name for p in (STUDY / "runs" / "tables").iterdir())
    for dataset in ["hopper-medium-replay-local"] + [f"{name}-small-local" for name in tables]:
        assert dataset in rows, dataset


# ---------------------------------------------------------------------------------------------------------
# docs/reproduction/report.py: the statistics, claims and verdicts the README quotes, generated from the runs

import hashlib  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402

import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from plas.files import read_json, write_json  # noqa: E402

REPORT = STUDY / "report.py"


def _study_module(path: Path, name: str):
    """One of docs/reproduction's scripts, imported from its file (they are not a package)."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _report_module():
    return _study_module(REPORT, "reproduction_report")


def _report(*args, cwd=REPO):
    return subprocess.run([sys.executable, str(REPORT), *map(str, args)], capture_output=True, text=True,
                          timeout=600, cwd=cwd)


def test_report_and_readme_parts_are_rebuilt_exactly_from_the_committed_runs():
    proc = _report("--readme", STUDY / "README.md", "--check")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    readme = (STUDY / "README.md").read_text()
    for part in ("claims", "rules", "power", "comparisons", "cells", "rows", "rows-last-k", "figure6",
                 "figure7"):
        assert f"<!-- report:{part} -->" in readme and f"<!-- /report:{part} -->" in readme, part
    # the paired comparisons, recomputed here by scipy from the runs' own summaries: Latent (mla 0.5)
    # against Figure 6's other max latent actions, seed by seed (the rebuild compares report.py with itself)
    from scipy import stats

    def finals(member: str) -> list[float]:
        return [json.loads((seed / member / "summary.json").read_text())["final_normalized_score"]
                for seed in sorted((STUDY / "runs" / "figure6").glob("seed*"))]

    comps = pd.read_csv(STUDY / "analysis" / "report" / "comparisons.csv")
    fig6 = comps[(comps.family == "figure6") & (comps.metric == "final")].set_index("b")
    assert len(fig6) == 3
    for member, rival in (("1", "mla 1"), ("2", "mla 2"), ("3", "mla 3")):
        t, p = stats.ttest_rel(finals("0"), finals(member))
        assert fig6.at[rival, "t"] == pytest.approx(t, rel=1e-4)
        assert fig6.at[rival, "p_t"] == pytest.approx(p, rel=1e-4)
        assert fig6.at[rival, "n"] == len(finals("0"))


def _main(capsys, *args) -> tuple[int, str]:
    """report.py's main in this process (no interpreter start per call), with what it printed to stderr."""
    code = _report_module().main([str(a) for a in args])
    return code, capsys.readouterr().err


def _shift_final(run: Path, delta: float) -> None:
    """Raise a run's final normalised score by delta in eval.csv and summary.json alike (and its last-k mean,
    eval.csv's sha256 and the summary's checksum), so that the run still counts: analysis checks the two files
    against each other."""
    evals = pd.read_csv(run / "eval.csv")
    evals.loc[evals.index[-1], "normalized_score"] += delta
    evals.to_csv(run / "eval.csv", index=False)
    s = read_json(run / "summary.json")
    s["final_normalized_score"] = float(evals["normalized_score"].iloc[-1])
    s["last_k_normalized_score"] = float(evals["normalized_score"].tail(s["last_k"]).mean())
    s["eval_csv_sha256"] = hashlib.sha256((run / "eval.csv").read_bytes()).hexdigest()  # (the run's record)
    write_json(s, run / "summary.json")  # with its checksum


@pytest.mark.slow  # 10-20 s: report.py several times over one Figure 6 row
def test_report_check_fails_when_a_run_changes(tmp_path, capsys):
    runs = tmp_path / "runs"
    shutil.copytree(STUDY / "runs" / "figure6", runs / "figure6")  # one Figure 6 row: 4 members x seeds
    out = tmp_path / "report"
    assert _main(capsys, "--runs", runs, "--out", out) == (0, "")
    assert _main(capsys, "--runs", runs, "--out", out, "--check") == (0, "")
    _shift_final(runs / "figure6" / "seed1" / "0", 1.0)
    code, err = _main(capsys, "--runs", runs, "--out", out, "--check")
    assert code == 1 and "cells.md differs" in err and "comparisons.csv differs" in err
    assert _main(capsys, "--runs", runs, "--out", out) == (0, "")  # the report again, from the changed run
    # a README part that was typed over, not generated, is found too, and is rewritten from the runs: the mean
    # ± sample sd of the seeds' final scores, worked out here from their summaries
    readme = tmp_path / "README.md"
    seeds = sorted(runs.glob("figure6/seed*"))
    for member, mla in (("3", "3"), ("0", "0.5")):
        key = f"cell.hopper-medium-replay-local.mla {mla}.final"
        readme.write_text(f"mla {mla} ends at <!-- report:{key} -->0.0 ± 0.0<!-- /report:{key} -->\n")
        code, err = _main(capsys, "--runs", runs, "--out", out, "--readme", readme, "--check")
        assert code == 1 and "README.md differs" in err, err
        assert _main(capsys, "--runs", runs, "--out", out, "--readme", readme)[0] == 0
        finals = [read_json(seed / member / "summary.json")["final_normalized_score"] for seed in seeds]
        expected = f"{statistics.mean(finals):.1f} ± {statistics.stdev(finals):.1f}"
        generated = f"<!-- report:{key} -->{expected}<!-- /report:{key} -->"
        assert readme.read_text() == f"mla {mla} ends at {generated}\n"
    readme.write_text("<!-- report:no-such-part --><!-- /report:no-such-part -->\n")
    code, err = _main(capsys, "--runs", runs, "--out", out, "--readme", readme, "--check")
    assert code == 2 and "no generated part named 'no-such-part'" in err
    # a run whose summary no longer agrees with its eval.csv is not counted: the report refuses, naming it
    summary = runs / "figure6" / "seed1" / "0" / "summary.json"
    s = read_json(summary)
    s["final_normalized_score"] += 30.0
    write_json(s, summary)
    code, err = _main(capsys, "--runs", runs, "--out", out, "--readme", readme)
    assert code == 2 and "1 run directory" in err and "not counted" in err and "seed1" in err


def test_report_refuses_a_missing_runs_folder_and_two_configurations_in_one_cell(tmp_path, capsys):
    code, err = _main(capsys, "--runs", tmp_path / "nowhere", "--out", tmp_path / "out")
    assert code == 2 and "runs folder" in err and "does not exist" in err
    runs = tmp_path / "runs"
    shutil.copytree(STUDY / "runs" / "figure6", runs / "figure6")
    summary = runs / "figure6" / "seed1" / "0" / "summary.json"
    s = read_json(summary)
    s["settings_digest"] = "0" * 16  # another configuration at the same (dataset, mla, epsilon)
    write_json(s, summary)
    code, err = _main(capsys, "--runs", runs, "--out", tmp_path / "out")
    assert code == 2 and "has 2 configurations" in err
    assert not (tmp_path / "out").exists()


def _comparisons(rows):
    cols = ["dataset", "a", "b", "mean_diff", "p_t", "p_holm"]
    return pd.DataFrame(rows, columns=cols)


def test_verdict_rules_on_fixed_comparisons():
    m = _report_module()
    up_sig = ("d1", "x", "y", +2.0, 0.01, 0.03)
    up_ns = ("d2", "x", "y", +2.0, 0.20, 0.40)
    down_sig = ("d3", "x", "y", -2.0, 0.001, 0.002)
    down_ns = ("d4", "x", "y", -1.0, 0.30, 0.60)
    # directional: all significant in the claimed direction -> supported; one against -> contradicted
    assert m.verdict("directional", _comparisons([up_sig, up_sig]), +1) == m.SUPPORTED
    assert m.verdict("directional", _comparisons([up_sig, up_ns]), +1) == m.NO_EFFECT
    assert m.verdict("directional", _comparisons([up_sig, down_sig]), +1) == m.CONTRADICTED
    assert m.verdict("directional", _comparisons([down_sig]), -1) == m.SUPPORTED
    assert m.verdict("directional", _comparisons([]), +1) == m.NOT_TESTABLE
    # a claim of no significant gain is never "supported": contradicted by significant gains on most
    # datasets or a significant loss everywhere, else no effect detected
    rule = "no-significant-gain"
    assert m.verdict(rule, _comparisons([up_sig, up_sig, up_ns]), +1) == m.CONTRADICTED
    assert m.verdict(rule, _comparisons([up_sig, up_ns, down_ns]), +1) == m.NO_EFFECT
    assert m.verdict(rule, _comparisons([down_sig, down_sig]), +1) == m.CONTRADICTED
    assert m.verdict(rule, _comparisons([down_sig, up_ns]), +1) == m.NO_EFFECT
    assert m.verdict(rule, _comparisons([up_ns, down_ns]), +1) != m.SUPPORTED
    # usually: more than half in the claimed direction
    assert m.verdict("usually", _comparisons([down_sig, down_sig, up_ns]), -1) == m.SUPPORTED
    assert m.verdict("usually", _comparisons([down_sig, up_ns]), -1) == m.NO_EFFECT
    assert m.verdict("usually", _comparisons([up_sig, up_sig, down_ns]), -1) == m.CONTRADICTED
    assert m.verdict("untestable", _comparisons([up_sig]), +1) == m.NOT_TESTABLE
    # no t-test (no spread, one seed): not testable
    assert m.verdict("directional", _comparisons([("d", "x", "y", 1.0, float("nan"), float("nan"))]),
                     +1) == m.NOT_TESTABLE
    assert "consistent" not in " ".join(m.RULES.values()).replace("never 'consistent'", "")


@pytest.mark.skipif(not _report_module().APPENDIX.is_file(), reason="the project's copy of the appendix")
def test_the_committed_excerpt_is_the_appendix_lines():
    m = _report_module()
    full = m.APPENDIX.read_text()
    assert (STUDY / "appendix_lines.txt").read_text() == m.excerpt(full)
    m.check_quotes(full)
    assert m.read_appendix(m.APPENDIX) == full


def test_claims_are_quoted_verbatim_from_their_lines():
    m = _report_module()
    text = m.read_appendix(m.EXCERPT)  # the committed lines: the report rebuilds without the paper's file
    m.check_quotes(text)
    lines = text.splitlines()
    assert "0.5 works the best" in lines[145 - 1] and "2 works well" in lines[145 - 1]
    assert "27.9\t51.9" in lines[71 - 1]
    assert m.appendix_labels(text, (161, 162)) == "389-390"
    with pytest.raises(m.ReportError, match="not on lines 144-145"):
        m.check_quotes(text.replace("0.5 works the best", "0.5 works best"))
    # words broken at a line end ("per-" / "formance") are found with and without the hyphen
    assert m.quoted("a good per-\nformance here", (1, 2)) == ("a good per-formance here",
                                                              "a good performance here")


def test_datasets_md_quotes_the_study_datas_record_as_generated():
    """docs/DATASETS.md's rows and paragraph on the study's files are what fingerprints.py makes from
    data_fingerprints.json (the committed record of the collection under the lock)."""
    record = json.loads((STUDY / "data_fingerprints.json").read_text())
    assert sorted(record) == sorted(("hopper-medium-replay", "hopper-medium-small", "hopper-expert-small",
                                     "hopper-medium-expert-small"))
    lock = (REPO / "requirements" / "lock.txt").read_text()
    for package in ("mujoco", "gymnasium", "stable-baselines3", "numpy"):  # made under the lock
        locked = re.search(rf"^{package}==(\S+)", lock, re.M).group(1)
        assert {e["collection"]["versions"][package] for e in record.values()} == {locked}, package
    proc = subprocess.run([sys.executable, str(STUDY / "fingerprints.py"), "--doc", str(REPO / "docs" /
                           "DATASETS.md"), "--check"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_a_runs_attempts_are_read_from_the_fall_of_its_wall_seconds():
    """wall_seconds restarts with each process: rows 1-3 of one attempt, then a resumed one (whose rows before
    its checkpoint kept the first attempt's times)."""
    attempts = _report_module().attempts
    assert attempts(pd.DataFrame({"wall_seconds": [10.0, 20.0, 30.0, 5.0, 15.0]})) == [30.0, 15.0]
    assert attempts(pd.DataFrame({"wall_seconds": [10.0, 20.0]})) == [20.0]
    assert attempts(pd.DataFrame({"wall_seconds": []})) == []


def test_report_names_the_one_commit_of_clean_runs_and_refuses_a_dirty_or_mixed_edition(tmp_path, capsys):
    runs = tmp_path / "runs"
    shutil.copytree(STUDY / "runs" / "figure6", runs / "figure6")
    summaries = sorted(p for p in runs.rglob("summary.json"))

    def set_provenance(path, **values):
        s = read_json(path)
        s["provenance"].update(values)
        write_json(s, path)

    for path in summaries:
        set_provenance(path, git_commit="a" * 40, git_dirty=False)
    out = tmp_path / "report"
    assert _main(capsys, "--runs", runs, "--out", out) == (0, "")
    assert json.loads((out / "numbers.json").read_text())["commit"] == "a" * 40
    set_provenance(summaries[3], git_dirty=True)
    code, err = _main(capsys, "--runs", runs, "--out", out)
    assert code == 2 and "not trained from a clean tree (git_dirty True)" in err
    assert str(summaries[3].parent) in err
    set_provenance(summaries[3], git_dirty=False, git_commit="b" * 40)
    code, err = _main(capsys, "--runs", runs, "--out", out)
    assert code == 2 and "the runs differ in their commit" in err


def test_part_times_read_a_runs_folder_given_as_a_relative_path(tmp_path, monkeypatch):
    """analyse.sh passes the runs folder relative to the checkout; the loaded runs' paths are absolute."""
    report = _report_module()
    shutil.copytree(STUDY / "runs" / "figure6" / "seed0", tmp_path / "runs" / "figure6" / "seed0")
    monkeypatch.chdir(tmp_path)
    times = report.part_times(Path("runs"), report.load_cells(Path("runs")))
    assert times.part.tolist() == ["figure6/seed0"] and times.runs.tolist() == [4]
    assert times.attempts.tolist() == [1] and 0.5 < times.hours.iloc[0] < 2


def test_the_sac_paragraph_says_a_jump_past_the_medium_target_only_where_there_was_one():
    fp = _study_module(STUDY / "fingerprints.py", "study_fingerprints")
    run = {"sac_evaluations": [[1000, 400.0], [2000, 900.0], [3000, 3000.0]], "sac_medium_step": 3000,
           "agent_training_steps": 3000, "medium_target_return": 1078.0, "behaviour_eval_return_mean": 3000.0}
    assert fp.jumped(run)
    assert "none of its 2 evaluations before it reached the target: the best was 900" in fp.jump(run)
    assert "it was also the last" in fp.jump(run)
    assert not fp.jumped({**run, "behaviour_eval_return_mean": 1100.0})  # met near the target
    assert not fp.jumped({**run, "sac_evaluations": [[1000, 1200.0], [3000, 3000.0]]})  # met before
    fell = {**run, "sac_evaluations": [[1000, 900.0], [2000, 400.0]]}
    assert "the last was 400 (step 2,000)" in fp.jump(fell)


def test_convergence_reads_each_runs_last_quarter_against_its_third(tmp_path):
    report = _report_module()
    evals = pd.DataFrame({"step": [50, 55, 75, 80, 100], "normalized_score": [99.0, 10.0, 20.0, 30.0, 50.0]})
    assert report.quarters(evals, 100) == (15.0, 40.0)  # (50, 75]: 55 and 75; (75, 100]: 80 and 100

    def run(name: str, third: float, last: float) -> str:
        folder = tmp_path / name
        folder.mkdir()
        pd.DataFrame({"step": [60, 70, 80, 90], "normalized_score": [third, third, last, last]}).to_csv(
            folder / "eval.csv", index=False)
        return str(folder)

    rows = []
    for cell, (mla, changes) in {"rise": (0.5, [4, 5, 6]), "fall": (1.0, [-4, -5, -6]),
                                 "flat": (2.0, [3, -3, 0.5]), "one": (3.0, [2])}.items():
        for seed, change in enumerate(changes):
            rows.append({"dataset": "d", "mla": mla, "epsilon": 0.0, "seed": seed, "policy_steps": 100,
                         "path": run(f"{cell}{seed}", 20.0 + seed, 20.0 + seed + change)})
    conv = report.convergence(pd.DataFrame(rows)).set_index("cell")
    assert conv.reading.to_dict() == {"mla 0.5": "rising", "mla 1": "falling", "mla 2": "no trend detected",
                                      "mla 3": "one run"}
    # the eval-to-eval sd: the last quarter (80, 90) of a run is (last, last), so 0 here; 50 and 30 below
    assert conv.within_sd.to_dict() == {"mla 0.5": 0.0, "mla 1": 0.0, "mla 2": 0.0, "mla 3": 0.0}
    # the peak of the mean curve: "rise" runs end at 20+seed+change, highest at step 80 (mean 20 + 1 + 5)
    assert conv.peak["mla 0.5"] == pytest.approx(26.0) and conv.peak_step["mla 0.5"] == 80
    assert conv.peak["mla 1"] == pytest.approx(21.0) and conv.peak_step["mla 1"] == 60  # falling: the start
    evals = pd.DataFrame({"step": [70, 80, 90, 100], "normalized_score": [0.0, 10.0, 60.0, 110.0]})
    assert report.last_quarter_sd(evals, 100) == pytest.approx(50.0)
    assert report.last_quarter_sd(evals.head(2), 100) != report.last_quarter_sd(evals.head(2), 100)  # NaN
    assert report.convergence_summary(conv.reset_index()) == (
        "of 4 cells: rising in 1 (d mla 0.5), falling in 1 (d mla 1), no trend detected in 1, one run in 1")
    assert conv.loc["mla 0.5", "change"] == pytest.approx(5.0) and conv.loc["mla 0.5", "n"] == 3
    assert conv.loc["mla 0.5", "ci_low"] == pytest.approx(5.0 - 4.302653 / 3 ** 0.5, abs=1e-5)
    assert "no trend detected" in report.convergence_md(conv.reset_index())


def test_parts_table_says_which_planned_parts_are_committed(tmp_path):
    report = _report_module()
    script = tmp_path / "run_study.sh"
    script.write_text("x=1\nPARTS=(figure6-seed0 table-medium-expert-b-0.05\n       figure7-0.1)\npart() {\n")
    assert report.planned_parts(script) == [("figure6-seed0", "figure6/seed0", 4),
                                            ("table-medium-expert-b-0.05",
                                             "tables/hopper-medium-expert-b/epsilon0.05", 5),
                                            ("figure7-0.1", "figure7/epsilon0.1", 5)]
    runs = tmp_path / "runs"
    paths = [runs / "figure6" / "seed0" / str(i) for i in range(4)] + \
        [runs / "tables" / "hopper-medium-expert-b" / "epsilon0.05" / str(i) for i in range(3)]
    table, missing = report.parts_md(runs, pd.DataFrame({"path": [str(p) for p in paths]}), script)
    assert missing == ["table-medium-expert-b-0.05", "figure7-0.1"]  # 3 of its 5 runs; none
    assert "| 3 of 5 " in table and "| 4 of 4 " in table
    script.write_text("PARTS=(figure6-seed0 table-hard-0)\n")
    with pytest.raises(report.ReportError, match="part 'table-hard-0' is none of the kinds"):
        report.planned_parts(script)
    script.write_text("parts=()\n")
    with pytest.raises(report.ReportError, match="no PARTS"):
        report.planned_parts(script)
    # the study's own script: Figure 6's 5 seeds, the 4 table parts, Figure 7's 5 epsilons
    assert len(report.planned_parts(STUDY / "run_study.sh")) == 14


def test_the_readme_types_no_result_every_decimal_outside_a_marker_is_a_setting():
    """Results are generated (report.py's markers); the only decimals typed in the README are the study's
    settings."""
    text = _report_module().MARK.sub("", (STUDY / "README.md").read_text())
    text = re.sub(r"`[^`]*`", "", re.sub(r"\]\([^)]*\)", "]", text))  # commands and link targets
    typed = set(re.findall(r"(?<![\w.])\d+\.\d+(?![\w.])", text))
    # the max latent actions and epsilons run, report.py's alpha and power, the runs' discount
    assert typed <= {"0.5", "0.05", "0.01", "0.1", "0.2", "0.8", "0.99"}, typed


def test_final_episodes_give_lengths_the_critics_q_and_the_discounted_return(tmp_path):
    report = _report_module()
    # an episode of 100 steps at 2 per step, discount 0.5: 2 * (1 - 0.5**100) / 0.5, i.e. 4
    assert report.discounted(200.0, 100, 0.5) == pytest.approx(4.0)
    assert report.discounted(3.0, 1, 0.99) == pytest.approx(3.0)
    rows = []
    for seed, (lengths, q) in enumerate([([10, 1000], 50.0), ([20, 1000], 70.0)]):
        run = tmp_path / f"r{seed}"
        run.mkdir()
        (run / "final_episodes.json").write_text(json.dumps({
            "returns": [float(n) for n in lengths], "episode_lengths": lengths, "max_episode_steps": 1000,
            "q1_mean": q, "discount": 0.9}))
        rows.append({"dataset": "d", "mla": 2.0, "epsilon": 0.0, "seed": seed, "path": str(run)})
    rows.append({"dataset": "d", "mla": 1.0, "epsilon": 0.0, "seed": 0, "path": str(tmp_path / "none")})
    ep = report.episodes(pd.DataFrame(rows))
    assert ep.cell.tolist() == ["mla 2"]  # mla 1's run has no file: the cell is left out
    r = ep.iloc[0]
    assert (r.runs, r.episodes, r.length, r.shortest, r.longest) == (2, 4, 507.5, 10, 1000)
    assert (r.at_limit, r.q1) == (2, 60.0)
    # reward 1 per step: (1 - 0.9**n) / 0.1 per episode
    assert r.discounted == pytest.approx(sum((1 - 0.9 ** n) / 0.1 for n in (10, 1000, 20, 1000)) / 4)
    assert r.discount_tail == pytest.approx(sum(0.9 ** n for n in (10, 1000, 20, 1000)) / 4)
    assert "| 2 of 4 " in report.episodes_md(ep)
