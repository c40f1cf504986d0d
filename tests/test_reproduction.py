"""The reproduction study's committed tables are what `python -m analysis` makes from its committed runs."""

import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
STUDY = REPO / "docs" / "reproduction"


def test_committed_tables_are_rebuilt_exactly_from_the_committed_runs(tmp_path):
    proc = subprocess.run(["bash", str(STUDY / "analyse.sh"), str(tmp_path), "tables"], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for part in ("tables", "tables-last3"):
        committed = sorted(p.name for p in (STUDY / "analysis" / part).iterdir())
        assert committed == sorted(p.name for p in (tmp_path / part).iterdir())
        for name in committed:
            assert (tmp_path / part / name).read_bytes() == (STUDY / "analysis" / part / name).read_bytes(), (
                name
            )
    rows = (STUDY / "analysis" / "tables" / "table3.md").read_text()
    for dataset in (
        "hopper-medium-small-local",
        "hopper-medium-replay-local",
        "hopper-medium-expert-b-small-local",
    ):
        assert dataset in rows
