"""The shipped quickstart file is what its recorded command makes under the lock: plas-collect run again
(about 6 minutes of SAC on one core), its arrays and qlearning transitions compared with the recorded
fingerprints (plas/data/shipped/hopper-quickstart-replay-40k.json)."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest

from plas.cli.collect import main as collect_main
from plas.data.fingerprints import differences, measure

SHIPPED = Path(__file__).resolve().parent.parent / "plas" / "data" / "shipped"


@pytest.mark.slow
def test_the_recorded_command_makes_the_shipped_quickstart_file_again(command, tmp_path):
    recorded = json.loads((SHIPPED / "hopper-quickstart-replay-40k.json").read_text())
    words = shlex.split(recorded["command"])
    assert words[0] == "plas-collect"
    out = tmp_path / "hopper-quickstart-replay-40k.hdf5"
    args = [w for w in words[1:] if not w.startswith("out=")]
    done = command(collect_main, *args, f"out={out}", f"work_dir={tmp_path / 'work'}", "progress=false",
                   prog="plas-collect")
    assert done.code == 0, done.err[-2000:]
    made = measure(out)
    assert not differences(made, recorded["fingerprints"]), (made, recorded["fingerprints"])
    assert made["metadata"] == recorded["fingerprints"]["metadata"]
