"""The README's commands, as a reader types them: every command line of its ```bash blocks is checked by the
cheapest call that would catch a stale one. A `plas` line is composed and printed (`--cfg job`: every group
option, key and value checked against conf/ and the schema, nothing trained); a `plas -m` line lists its jobs
(`--cfg hydra`: the sweep composed with its launcher and sweeper); `plas-collect` lines are composed the same
way; other commands must know the subcommand they name (`--help`). The set-up lines (venv, pip) are what
.ci/run itself runs, and the test command is this suite."""

from __future__ import annotations

import importlib
import importlib.util
import json
import re
import shlex
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
# the set-up and the test command (run by .ci/run itself), not checked here
SKIPPED = ("python3 -m venv", "pip install", "python -m pytest")


def command_lines(text: str) -> list[str]:
    """The commands of the ```bash blocks: continuation lines joined, comments dropped."""
    lines = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #")[0].strip()
            if line and not line.startswith("#"):
                lines.append(line)
    return lines


def test_command_lines_joins_continuations_and_drops_comments():
    text = "x\n```bash\nplas a=1 \\\n     b=2   # note\n# only a comment\n```\n```text\nplas c\n```\n"
    assert command_lines(text) == ["plas a=1       b=2"]


def checked_calls(line: str) -> list[tuple[str, list[str]]]:
    """(entry point, argv) of the cheap calls that check README line `line`. A `plas -m` line is listed by
    the `list` launcher; the launcher it names, with its `hydra.launcher.*` settings, is composed on its own
    (`--cfg hydra`), since the list launcher takes none of them."""
    words = shlex.split(line)
    if words[:3] == ["python", "-m", "analysis"]:
        program, args = "plas-analysis", words[3:]
    elif words[:2] == ["python", "-m"]:
        program, args = {"plas": "plas", "plas.bench": "plas-bench"}.get(words[2], words[2]), words[3:]
    else:
        program, args = words[0], words[1:]
    assert program in SCRIPTS, f"README runs {program!r}, which pyproject.toml does not install"
    entry = SCRIPTS[program]
    if program not in ("plas", "plas-collect"):
        return [(entry, [a for a in args if not a.startswith("-")][:1] + ["--help"])]
    if "--cfg" in args:
        return [(entry, args)]
    if "-m" not in args:
        return [(entry, args + ["--cfg", "job"])]
    launcher = [a for a in args if a.startswith(("hydra/launcher=", "hydra.launcher."))]
    # narrowed to one dataset and seed: the sweep is composed and listed the same, in a fraction of the time
    listed = [a for a in args if a not in launcher] + ["hydra/launcher=list", "dataset=hopper-medium",
                                                       "seed=0"]
    return [(entry, listed)] + ([(entry, launcher + ["--cfg", "hydra"])] if launcher else [])


LINES = [line for line in command_lines(README.read_text()) if not line.startswith(SKIPPED)]


def test_the_readme_shows_commands():
    assert len(LINES) >= 15 and any(line.startswith("plas -m") for line in LINES)


@pytest.mark.parametrize("line", LINES)
def test_readme_command(line, command, tmp_path):
    for entry, argv in checked_calls(line):
        module, _, function = entry.partition(":")
        main = getattr(importlib.import_module(module), function)
        done = command(main, *argv, prog=line.split()[0], cwd=tmp_path,
                       env={"PLAS_DATA_DIR": tmp_path / "data", "PLAS_CVAE_CACHE": tmp_path / "cache"})
        said = f"{line}\n  checked as {entry} {' '.join(argv)}\n{done.out[-1000:]}{done.err[-2000:]}"
        assert done.code == 0, said
        # (a multirun's sweeper records the sweep, multirun.yaml, in its directory even when nothing runs)
        written = [p for p in tmp_path.rglob("*") if p.is_file() and p.name != "multirun.yaml"]
        assert not written, f"{line}: the check wrote {written}"


def test_the_quickstart_file_is_shipped_with_its_recorded_fingerprints():
    """The quickstart reads the shipped file (conf/dataset/quickstart.yaml), whose fingerprints are the
    recorded ones (plas/data/shipped/*.json; tests/test_quickstart_data.py, slow, collects it again)."""
    from plas.common import resolve_path
    from plas.config_tree import compose
    from plas.data.fingerprints import differences, measure

    cfg = compose(["experiment=quickstart"])
    path = resolve_path(cfg.dataset.path)
    assert str(cfg.dataset.path).startswith("pkg://plas/") and path.is_file(), path
    recorded = json.loads(path.with_suffix(".json").read_text())
    assert not differences(measure(path), recorded["fingerprints"])
    assert recorded["command"].startswith("plas-collect ")


def test_the_readme_quickstart_table_is_generated_from_the_committed_runs():
    """docs/quickstart/seedN/ hold the runs the README's table and times come from (python
    docs/quickstart/make.py remakes both)."""
    spec = importlib.util.spec_from_file_location("quickstart_make", ROOT / "docs" / "quickstart" / "make.py")
    make = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make)
    text = README.read_text()
    for key, block in make.generated().items():
        start, end = make.section(text, key)
        assert text[start:end] == block, f"README's quickstart {key} is not what docs/quickstart/ gives"


def test_the_readme_links_lead_to_files_of_the_repository():
    links = re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", README.read_text())
    assert links and not [link for link in links if not (ROOT / link).exists()]
