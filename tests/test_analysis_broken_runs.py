"""Issue 14, class 9: no run directory, however broken, stops an analysis command or `plas-sweep summary`.
Real runs (the study's first edition, tests/fixtures/study-1st) are copied into a tree and broken for real
beside good ones: summary.json of the wrong type, with text, booleans or NaN for numbers, empty, truncated,
binary, huge, a directory, a link to /dev/zero or to nothing, a named pipe; eval.csv binary, with NUL bytes, a
directory, a pipe; .hydra files garbled; links looping, pointing up the tree or to nothing; nesting deeper
than Python's recursion limit. Every command finishes, lists each broken directory on a `left out:` line
naming the file and what is wrong, and gives exactly the numbers of the same tree without them."""

from __future__ import annotations

import contextlib
import inspect
import io
import json
import os
import shutil
import signal
import sys
from pathlib import Path

import pandas as pd
import pytest

from analysis import common
from analysis.__main__ import main as analysis_main
from analysis.runs import Metric, load_runs
from plas.cli.sweep import main as sweep_main
from plas.files import write_json
from plas.sweeps.summary import IDENTITY, grouped
from plas.train.run_dir import walk_runs

REPRO = Path(__file__).resolve().parent / "fixtures" / "study-1st"  # the study's first edition (its README)
COMMANDS = ("tables", "sensitivity", "ablation", "curves", "aggregate")
EXTRA = {"aggregate": ["--reps", "50"]}
FAMILY = ["family", "family_id", "family_name"]  # Figures 6-7's lines: a run with a garbled config is its own


def _summary(d: Path) -> dict:
    return {k: v for k, v in json.loads((d / "summary.json").read_text()).items() if k != "sha256"}


def _rewrite(change):
    """summary.json changed and written with a valid checksum: only the type check can catch it."""
    def make(d: Path):
        write_json(change(_summary(d)), d / "summary.json")
    return make


def _raw(data: bytes | str, name: str = "summary.json"):
    def make(d: Path):
        (d / name).unlink()
        (d / name).write_bytes(data.encode() if isinstance(data, str) else data)
    return make


def _replace(name: str, make_new):
    def make(d: Path):
        (d / name).unlink()
        make_new(d / name)
    return make


def _sparse(size: int):
    def make(path: Path):
        with open(path, "wb") as f:
            f.truncate(size)  # a hole: no disk space, but stat says `size` bytes
    return make


def _symlink(target: str):
    return lambda path: path.symlink_to(target)


def _no_keys(*keys):
    return _rewrite(lambda s: {k: v for k, v in s.items() if k not in keys})


def _garbage(n: int) -> bytes:
    return bytes((i * 7919 + 13) % 256 for i in range(n))


HEADER = "step,return_mean,return_std,normalized_score,episodes,wall_seconds\n"

# case: (what is done to a copy of a real run, what its `left out:` line says, the row status plas-sweep
# summary gives it: "unreadable", or "completed" where only a file the sweep table does not read is broken)
CASES = {
    "summary list": (_raw("[1, 2]"), "summary.json unreadable: not a JSON object (an array)", "unreadable"),
    "summary string": (_raw('"completed"'), "not a JSON object (a string)", "unreadable"),
    "summary number": (_raw("12.3"), "not a JSON object (a number)", "unreadable"),
    "summary null": (_raw("null"), "not a JSON object (null)", "unreadable"),
    "score as text": (
        _rewrite(lambda s: {**s, "final_normalized_score": "12.3"}),
        "'final_normalized_score' is a string ('12.3'), not a finite number",
        "unreadable",
    ),
    "score abc": (
        _rewrite(lambda s: {**s, "final_return": "abc"}),
        "'final_return' is a string ('abc')",
        "unreadable",
    ),
    "score bool": (
        _rewrite(lambda s: {**s, "final_return": True}),
        "'final_return' is true, not a finite number",
        "unreadable",
    ),
    "score NaN": (
        _rewrite(lambda s: {**s, "final_normalized_score": float("nan")}),
        "'final_normalized_score' is a non-finite number (nan)",
        "unreadable",
    ),
    "return Infinity": (
        _rewrite(lambda s: {**s, "final_return": float("inf")}),
        "'final_return' is a non-finite number (inf)",
        "unreadable",
    ),
    "provenance text": (
        _rewrite(lambda s: {**s, "provenance": "git abc"}),
        "'provenance' is a string, not an object",
        "unreadable",
    ),
    "commit number": (
        _rewrite(lambda s: {**s, "provenance": {**s["provenance"], "git_commit": 12}}),
        "'provenance' 'git_commit' is a number (12), not a string",
        "unreadable",
    ),
    "seed float": (
        _rewrite(lambda s: {**s, "seed": 1.5}),
        "'seed' is a number (1.5), not a whole number",
        "unreadable",
    ),
    "seed text": (
        _rewrite(lambda s: {**s, "seed": "0"}),
        "'seed' is a string ('0'), not a whole number",
        "unreadable",
    ),
    "digest int": (
        _rewrite(lambda s: {**s, "settings_digest": 123}),
        "'settings_digest' is a number (123), not a string",
        "unreadable",
    ),
    "baseline item": (
        _rewrite(lambda s: {**s, "decoder_baseline": {**s["decoder_baseline"], "returns": [1.0, "x"]}}),
        "'decoder_baseline' 'returns' item 2 is a string",
        "unreadable",
    ),
    "no status": (_no_keys("status"), "summary.json unreadable: no 'status'", "unreadable"),
    "no final numbers": (
        _no_keys("final_return", "final_normalized_score"),
        "no 'final_return' in summary.json",
        "completed",
    ),
    "summary empty": (_raw(""), "summary.json unreadable: empty file", "unreadable"),
    "summary truncated": (
        lambda d: (d / "summary.json").write_text((d / "summary.json").read_text()[:300]),
        "not valid JSON",
        "unreadable",
    ),
    "summary binary": (_raw(_garbage(3000)), "not valid JSON", "unreadable"),
    "summary not utf-8": (_raw(b'{"status": "completed\xff\xfe"}'), "not valid JSON", "unreadable"),
    "summary nested deep": (_raw("[" * 100000), "not valid JSON", "unreadable"),
    "summary huge": (
        _replace("summary.json", _sparse(60 * 2**20)),
        "summary.json unreadable: 62914560 bytes, more than the 4194304",
        "unreadable",
    ),
    "summary directory": (
        _replace("summary.json", lambda p: p.mkdir()),
        "summary.json unreadable: a directory, not a file",
        "unreadable",
    ),
    "summary to /dev/zero": (
        _replace("summary.json", _symlink("/dev/zero")),
        "a character device, not a file",
        "unreadable",
    ),
    "summary to nothing": (
        _replace("summary.json", _symlink("gone.json")),
        "a symbolic link to gone.json, which does not exist",
        "unreadable",
    ),
    "summary to a directory": (
        _replace("summary.json", _symlink(".hydra")),
        "summary.json unreadable: a directory, not",
        "unreadable",
    ),
    "summary link loop": (
        _replace("summary.json", _symlink("summary.json")),
        "a loop of symbolic links",
        "unreadable",
    ),
    "summary fifo": (
        _replace("summary.json", os.mkfifo),
        "summary.json unreadable: a named pipe (FIFO), not a file",
        "unreadable",
    ),
    "eval binary": (_raw(_garbage(3000), "eval.csv"), "eval.csv unreadable: not UTF-8 text", "completed"),
    "eval NUL": (
        _raw(HEADER + "1000,1\0\0,2,3,10,1.0\n", "eval.csv"),
        "eval.csv unreadable: NUL bytes in it: not text",
        "completed",
    ),
    "eval not utf-8": (
        _raw(HEADER.encode() + b"1000,1\xff,2,3,10,1.0\n", "eval.csv"),
        "eval.csv unreadable: not UTF-8 text (byte",
        "completed",
    ),
    "eval directory": (
        _replace("eval.csv", lambda p: p.mkdir()),
        "eval.csv unreadable: a directory, not a file",
        "completed",
    ),
    "eval header only": (
        _raw(HEADER, "eval.csv"),
        "eval.csv disagrees with summary.json: final_return",
        "completed",
    ),
    "eval columns": (
        _raw("a,b\n1,2\n", "eval.csv"),
        "eval.csv has no 'step' and 'return_mean' columns",
        "completed",
    ),
    "eval fifo": (
        _replace("eval.csv", os.mkfifo),
        "eval.csv unreadable: a named pipe (FIFO), not a file",
        "completed",
    ),
    "eval huge": (
        _replace("eval.csv", _sparse(70 * 2**20)),
        "eval.csv unreadable: 73400320 bytes, more than",
        "completed",
    ),
    "eval to nothing": (
        _replace("eval.csv", _symlink("gone.csv")),
        "eval.csv unreadable: a symbolic link to gone.csv",
        "completed",
    ),
}
if os.geteuid() != 0:  # root reads a file whatever its mode says
    CASES["summary unreadable"] = (lambda d: (d / "summary.json").chmod(0), "Permission denied", "unreadable")

# Hydra's records of counted runs garbled: the run still counts (its numbers and identity are in its
# checksummed summary.json), with a `warning:` line; garbled overrides only change the sweep table's
# `overrides` cell.
CONFIG = {
    "config bad yaml": (
        lambda p: p.write_text("policy: [unclosed\n  : :"),
        ".hydra/config.yaml: not valid YAML",
    ),
    "config binary": (lambda p: p.write_bytes(_garbage(2000)), ".hydra/config.yaml: not UTF-8 text"),
    "config directory": (lambda p: p.mkdir(), ".hydra/config.yaml: a directory, not a file"),
    "config list": (
        lambda p: p.write_text("- policy\n- dataset\n"),
        ".hydra/config.yaml: a YAML list, not a mapping",
    ),
    "config fifo": (os.mkfifo, ".hydra/config.yaml: a named pipe (FIFO), not a file"),
    "config huge": (_sparse(5 * 2**20), ".hydra/config.yaml: 5242880 bytes, more than"),
}
OVERRIDES = {
    "overrides bad yaml": (lambda p: p.write_text("- [unclosed"), ".hydra/overrides.yaml: not valid YAML"),
    "overrides binary": (lambda p: p.write_bytes(_garbage(500)), ".hydra/overrides.yaml: not UTF-8 text"),
    "overrides directory": (lambda p: p.mkdir(), ".hydra/overrides.yaml: a directory, not a file"),
    "overrides fifo": (os.mkfifo, ".hydra/overrides.yaml: a named pipe (FIFO), not a file"),
    "overrides mapping": (
        lambda p: p.write_text("seed: 0\n"),
        ".hydra/overrides.yaml: not a list of overrides",
    ),
}
# Nesting depth of one broken run. test_the_search_does_not_recurse lowers the recursion limit below it (a
# tree deeper than the default limit would break pytest's own clean-up of its temporary folders, which
# recurses).
DEPTH = 400


def _slug(case: str) -> str:
    return case.replace(" ", "_").replace("/", "")


def _good_runs(root: Path) -> list[Path]:
    return sorted(p.parent for p in (root / "good").rglob("summary.json"))


def _build(tmp: Path) -> tuple[Path, Path, dict[str, tuple[Path, str]]]:
    """(the clean tree, the same tree with broken runs beside the good ones, {case: (its directory,
    reason)})."""
    clean, broken = tmp / "clean", tmp / "broken"
    for root in (clean, broken):
        shutil.copytree(REPRO / "tables", root / "good")  # 12 runs: 2 datasets x Latent / Latent+P x 3 seeds
    spares = sorted(p.parent for p in (REPRO / "figure6").rglob("summary.json")) + \
        sorted(p.parent for p in (REPRO / "figure7").rglob("summary.json"))  # other configurations than good/
    where = {}
    for i, (case, (make, why, _)) in enumerate(CASES.items()):
        d = broken / "bad" / _slug(case)
        shutil.copytree(spares[i % len(spares)], d)
        make(d)
        where[case] = (d, why)
    # garbled Hydra records of good runs (hopper-medium-expert-b's six: config; hopper-medium-small's:
    # overrides)
    good = _good_runs(broken)
    for d, (case, (make, why)) in zip(good[:6], CONFIG.items(), strict=True):
        (d / ".hydra" / "config.yaml").unlink()
        make(d / ".hydra" / "config.yaml")
        where[case] = (d, why)
    for d, (case, (make, why)) in zip(good[6:], OVERRIDES.items(), strict=False):
        (d / ".hydra" / "overrides.yaml").unlink()
        make(d / ".hydra" / "overrides.yaml")
        where[case] = (d, why)
    # a job that died before its summary.json, its config garbled
    crashed = broken / "bad" / "crashed"
    (crashed / ".hydra").mkdir(parents=True)
    (crashed / ".hydra" / "config.yaml").write_bytes(b"\xff\xfe" + _garbage(100))
    where["crashed, config binary"] = (
        crashed,
        "no summary.json (the job never started or died before writing); .hydra/config.yaml: not UTF-8 text",
    )
    # the tree itself
    tree = broken / "bad" / "tree"
    (tree / "loop").mkdir(parents=True)
    (tree / "loop" / "a").symlink_to("..")  # a loop up the tree: loop/a/loop/a/...
    (tree / "self").symlink_to(".")
    (tree / "up").symlink_to(tmp)  # above the root: the clean tree lies there, it must not be counted twice
    (tree / "gone").symlink_to("/nonexistent/run")
    (tree / "ping").symlink_to("pong")
    (tree / "pong").symlink_to("ping")
    where["loop up"] = (tree / "loop" / "a", "a symbolic link to the directory .., not followed")
    where["loop self"] = (tree / "self", "a symbolic link to the directory ., not followed")
    where["link above the root"] = (tree / "up", f"a symbolic link to the directory {tmp}, not followed")
    where["dangling link"] = (tree / "gone", "a symbolic link to /nonexistent/run, which does not exist")
    where["link loop"] = (tree / "ping", "a loop of symbolic links")
    where["link loop, other end"] = (tree / "pong", "a loop of symbolic links")
    deep = tree / "deep" / Path(*["d"] * DEPTH)
    shutil.copytree(spares[0], deep)
    _raw("null")(deep)
    where["deep"] = (deep, "summary.json unreadable: not a JSON object (null)")
    (broken / "a_file").write_text("not a run\n")
    where["a path that is a file"] = (broken / "a_file", "not a directory")
    return clean, broken, where


@contextlib.contextmanager
def _deadline(seconds: int):
    """Fail instead of hanging (a read of a named pipe waits for a writer forever)."""
    def stop(*_):
        raise TimeoutError(f"no answer in {seconds} s: a read hangs")
    previous = signal.signal(signal.SIGALRM, stop)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _call(main, argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), _deadline(120):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def trees(tmp_path_factory):
    return _build(tmp_path_factory.mktemp("trees"))


@pytest.fixture(scope="module")
def results(trees, tmp_path_factory):
    """Every command once over the clean tree and once over the broken one (plus a file given as a path)."""
    clean, broken, _ = trees
    out = tmp_path_factory.mktemp("out")
    done = {}
    with pytest.MonkeyPatch.context() as m:
        m.setattr(common, "FORMATS", ("png",))  # the numbers are in the CSVs; PDF and SVG only cost time here
        for command in COMMANDS:
            for name, paths in (("clean", [clean]), ("broken", [broken, broken / "a_file"])):
                code, printed, err = _call(analysis_main, [command, *map(str, paths), "--out",
                                                           str(out / name / command), "--dpi", "10",
                                                           *EXTRA.get(command, [])])
                done[command, name] = (code, printed, err, out / name / command)
    for name, root in (("clean", clean), ("broken", broken)):
        done["summary", name] = (*_call(sweep_main, ["summary", str(root)]), root)
    done["best", "broken"] = _call(sweep_main, ["summary", str(broken), "--best", "epsilon"])
    return done


def _left_out(printed: str) -> list[str]:
    return [line for line in printed.splitlines() if line.strip().startswith("left out:")]


def _line_of(lines: list[str], path: Path) -> str:
    found = [line for line in lines if f"left out: {path} " in line]
    assert len(found) == 1, (path, lines)
    return found[0]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_broken_directory_is_left_out_by_name_and_reason(trees, results, command):
    _, _, where = trees
    code, printed, err, _ = results[command, "broken"]
    assert code == 0 and err == "" and "Traceback" not in printed
    lines = _left_out(printed)
    for case, (path, why) in where.items():
        if case in CONFIG or case in OVERRIDES:
            continue
        assert why in _line_of(lines, path), case
    assert len(lines) == len(where) - len(CONFIG) - len(OVERRIDES)  # nothing else, and nothing twice
    warnings = [line for line in printed.splitlines() if line.strip().startswith("warning:")]
    assert len(warnings) == len(CONFIG)
    for case in CONFIG:
        path, why = where[case]
        [line] = [w for w in warnings if f"warning: {path} " in w]
        assert why in line and "counted from its summary.json" in line, line


def _normalised(path: Path, roots: tuple[Path, Path]) -> pd.DataFrame:
    text = path.read_text()
    for root in roots:
        text = text.replace(str(root), "ROOT")
    df = pd.read_csv(io.StringIO(text))
    df = df.drop(columns=[c for c in FAMILY if c in df.columns])
    return df.sort_values(list(df.columns)).reset_index(drop=True) if len(df) else df


@pytest.mark.parametrize("command", COMMANDS)
def test_the_good_runs_give_exactly_the_numbers_of_the_clean_tree(trees, results, command):
    clean, broken, _ = trees
    _, _, _, clean_out = results[command, "clean"]
    code, _, _, broken_out = results[command, "broken"]
    assert code == 0 and results[command, "clean"][0] == 0
    runs = pd.read_csv(broken_out / "runs.csv")
    assert runs.included.sum() == 12 and len(runs) == 12 + len(trees[2]) - len(CONFIG) - len(OVERRIDES)
    for name in sorted(p.name for p in clean_out.glob("*.csv")):
        if name == "runs.csv":  # the broken tree's runs.csv also lists the broken ones
            theirs = _normalised(broken_out / name, (clean, broken))
            theirs = theirs[theirs.included].reset_index(drop=True)
        else:
            theirs = _normalised(broken_out / name, (clean, broken))
        pd.testing.assert_frame_equal(theirs, _normalised(clean_out / name, (clean, broken)), obj=name,
                                      # (runs.csv: the broken runs' empty seeds make floats)
                                      check_dtype=False)
    for md in clean_out.glob("*.md"):  # the tables as printed (no family, no path in them)
        assert (broken_out / md.name).read_text() == md.read_text(), md.name


def test_a_tree_of_broken_runs_only_exits_2_with_one_line(trees, tmp_path):
    _, broken, where = trees
    code, printed, err = _call(analysis_main, ["tables", str(broken / "bad"), "--out", str(tmp_path / "out")])
    assert code == 2 and len(err.splitlines()) == 1
    assert err.startswith("analysis tables: error: no usable run in ") and "none counted" in err
    lines = _left_out(printed)
    assert all(why in _line_of(lines, path) for path, why in where.values() if broken / "bad" in path.parents)
    assert not (tmp_path / "out").exists()


def test_a_filter_never_hides_a_run_whose_summary_cannot_be_read(trees, tmp_path):
    """--dataset keeps the runs of one dataset; one whose summary.json cannot be read may be of any, so it is
    listed whatever the filter (the copies with a readable summary.json are of other datasets: not
    considered)."""
    _, broken, where = trees
    code, printed, _ = _call(analysis_main, ["tables", str(broken), str(broken / "a_file"), "--out",
                                             str(tmp_path / "out"), "--dataset", "hopper-medium-small-local"])
    assert code == 0
    lines = _left_out(printed)
    unread = {
        case: (path, why)
        for case, (path, why) in where.items()
        if case not in CONFIG
        and case not in OVERRIDES
        and (case not in CASES or CASES[case][2] == "unreadable")
    }
    assert all(why in _line_of(lines, path) for path, why in unread.values()) and len(lines) == len(unread)
    runs = pd.read_csv(tmp_path / "out" / "runs.csv")
    assert runs.included.sum() == 6 and set(runs[runs.included].dataset) == {"hopper-medium-small-local"}


def test_sweep_summary_lists_every_broken_job_and_pools_only_the_good_ones(trees, results):
    clean, broken, where = trees
    code, printed, err, _ = results["summary", "broken"]
    assert code == 0 and err == "" and results["summary", "clean"][0] == 0
    lines = [line for line in printed.splitlines() if line.startswith("left out: ")]
    table = pd.read_csv(broken / "summary.csv")
    status = dict(zip(table.job, table.status, strict=True))
    listed = 0
    for case, (path, why) in where.items():
        job = os.path.relpath(path, broken)
        if case == "a path that is a file":
            continue  # not a path given to this command
        if case == "crashed, config binary":
            assert job not in status  # no summary.json, no record of a refused job: no row, as before
            continue
        # a job whose summary.json is intact: only a file the sweep table does not read (eval.csv, .hydra) is
        # broken, or its summary has no final numbers (an empty score, never in a mean)
        if case in CONFIG or case in OVERRIDES or case in CASES and CASES[case][2] == "completed":
            assert status[job] == "completed", case
            continue
        [line] = [x for x in lines if x.startswith(f"left out: {job}: ")]
        assert why.replace("summary.json unreadable: ", "") in line, (case, line)
        assert status[job] == ("unreadable" if case in CASES or case == "deep" else "not searched"), case
        listed += 1
    assert len(lines) == listed  # nothing else, and nothing twice
    for case in OVERRIDES:
        [cell] = table[table.job == os.path.relpath(where[case][0], broken)].overrides
        assert cell.startswith(f"({where[case][1]}"), cell
    # the good jobs' rows are the clean tree's, bar the garbled overrides cells
    mine = pd.read_csv(clean / "summary.csv").set_index("job").drop(columns=["overrides"])
    theirs = table.set_index("job").drop(columns=["overrides"]).loc[mine.index]
    # (the unreadable rows' empty seeds make floats)
    pd.testing.assert_frame_equal(theirs, mine, check_dtype=False)
    # and pooled per configuration: the good ones as in the clean tree (beside them, the copies whose
    # summary.json is intact: only their eval.csv, which the sweep table does not read, is broken)
    assert "one row per configuration" in printed
    by = ["dataset", "max_latent_action", "epsilon"]
    mine = grouped(pd.read_csv(clean / "summary.csv"), by).set_index(IDENTITY)
    theirs = grouped(table, by).set_index(IDENTITY).loc[mine.index]
    pd.testing.assert_frame_equal(theirs, mine)


def test_sweep_summary_best_leaves_out_the_runs_whose_config_is_garbled(trees, results):
    _, broken, where = trees
    code, printed, err = results["best", "broken"]
    assert code == 0 and err == ""
    [line] = [x for x in printed.splitlines() if x.startswith("left out of --best: ")]
    assert line.startswith(
        f"left out of --best: {len(CONFIG)} runs whose .hydra/config.yaml is missing, unusable"
    )
    assert all(os.path.relpath(where[case][0], broken) in line for case in CONFIG)


def test_load_runs_never_follows_a_link_out_of_the_tree(trees):
    _, broken, _ = trees
    runs, _ = load_runs([broken / "bad" / "tree"], Metric("final"))
    assert not any(r.included for r in runs)
    assert {r.status for r in runs} == {"not searched", "unreadable"}  # the links, and the deep run


def test_the_search_does_not_recurse(trees):
    """A walk that recursed once per level (os.walk before Python 3.12) would fail on nesting deeper than the
    recursion limit; here the limit is set below the tree's depth."""
    _, broken, where = trees
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(len(inspect.stack()) + DEPTH // 2)
    try:
        [run], _ = load_runs([broken / "bad" / "tree" / "deep"], Metric("final"))
    finally:
        sys.setrecursionlimit(limit)
    assert run.path == where["deep"][0] and not run.included and run.reason == where["deep"][1]


def test_a_folder_that_cannot_be_listed_is_reported(tmp_path, monkeypatch):
    """(Simulated: the tests run as root, whom a mode of 000 does not stop.)"""
    (tmp_path / "a" / "locked").mkdir(parents=True)
    real = os.scandir

    def scandir(path):
        if Path(path).name == "locked":
            raise PermissionError(13, "Permission denied", str(path))
        return real(path)

    monkeypatch.setattr(os, "scandir", scandir)
    skipped = []
    assert [p for p, _ in walk_runs(tmp_path, skipped)] == [tmp_path, tmp_path / "a"]
    assert skipped == [(tmp_path / "a" / "locked", "cannot be listed (Permission denied)")]


def test_a_summary_that_cannot_be_opened_is_reported(tmp_path, monkeypatch):
    """(Simulated, as above: `summary.json unreadable` in CASES makes it for real where the tests do not run
    as root.)"""
    run = tmp_path / "run"
    shutil.copytree(sorted((REPRO / "tables").rglob("summary.json"))[0].parent, run)
    real = os.open

    def open_(path, *args, **kw):
        if Path(path) == run / "summary.json":
            raise PermissionError(13, "Permission denied", str(path))
        return real(path, *args, **kw)

    monkeypatch.setattr(os, "open", open_)
    [record], _ = load_runs([run], Metric("final"))
    assert not record.included and record.reason == "summary.json unreadable: Permission denied"
