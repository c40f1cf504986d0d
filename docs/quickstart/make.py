"""The README's quickstart table, from runs: `plas experiment=quickstart seed=N` for seeds 0, 1 and 2 as a
user types it (torch's default threads), each timed as a whole process, their small files kept in
docs/quickstart/seedN/, and the table and the times written between the README's markers.

    python docs/quickstart/make.py          # run the three seeds (a few minutes each), then write the README
    python docs/quickstart/make.py --table  # only rebuild the README's table from the committed files

tests/test_readme.py checks that the README's table is the one these files give.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
README = HERE.parent.parent / "README.md"
SEEDS = (0, 1, 2)
KEEP = ("summary.json", "eval.csv", "decoder_baseline.json")


def run_seed(seed: int, work: Path) -> float:
    """One quickstart run in a fresh folder (its own CVAE cache: the first run's CVAE is trained too); the
    seconds the whole command took."""
    env = dict(os.environ, PLAS_CVAE_CACHE=str(work / "cache"), PLAS_DATA_DIR=str(work / "data"))
    start = time.perf_counter()
    subprocess.run(["plas", "experiment=quickstart", f"seed={seed}", f"hydra.run.dir={work / 'run'}"],
                   env=env, check=True, cwd=work, stdout=subprocess.DEVNULL)
    seconds = time.perf_counter() - start
    kept = HERE / f"seed{seed}"
    shutil.rmtree(kept, ignore_errors=True)
    kept.mkdir(parents=True)
    for name in KEEP:
        shutil.copy2(work / "run" / name, kept / name)
    (kept / "time.json").write_text(json.dumps({"wall_seconds": round(seconds, 1)}) + "\n")
    return seconds


def cell(ret: float, norm: float) -> str:
    return f"{ret:.1f} ({norm:.1f})"


def table() -> str:
    """The README's table from the committed files: return (normalised score) per seed."""
    rows = ["| seed | policy, final | policy, mean of last 3 evaluations | decoder baseline "
            "| data's behaviour | final / decoder |", "|---:|---:|---:|---:|---:|---:|"]
    for seed in SEEDS:
        s = json.loads((HERE / f"seed{seed}" / "summary.json").read_text())
        assert s["status"] == "completed" and s["seed"] == seed, (seed, s["status"])
        base, data = s["decoder_baseline"], s["data_behaviour"]
        rows.append(f"| {seed} | {cell(s['final_return'], s['final_normalized_score'])} | "
                    f"{cell(s['last_k_return'], s['last_k_normalized_score'])} | "
                    f"{cell(base['return_mean'], base['normalized_score'])} | "
                    f"{cell(data['returns'][0], data['normalized_scores'][0])} | "
                    f"{s['final_return'] / base['return_mean']:.2f} |")
    return "\n".join(rows)


def times() -> str:
    t = [json.loads((HERE / f"seed{seed}" / "time.json").read_text())["wall_seconds"] for seed in SEEDS]
    s = json.loads((HERE / "seed0" / "summary.json").read_text())["provenance"]
    return (f"Each run took {min(t):.0f}-{max(t):.0f} s on this project's 2-core machine ({s['device']}; "
            "whole command, the CVAE trained, nothing else running), measured by "
            "`python docs/quickstart/make.py`, which also remakes this table from the runs' files in "
            "docs/quickstart/.")


def section(text: str, key: str) -> tuple[int, int]:
    """Where the README's generated block `key` lies: between <!-- quickstart-KEY --> and its closing
    marker."""
    start = text.index(f"<!-- quickstart-{key} -->\n") + len(f"<!-- quickstart-{key} -->\n")
    return start, text.index(f"<!-- /quickstart-{key} -->", start)


def generated() -> dict[str, str]:
    return {"table": table() + "\n", "time": times() + "\n"}


def write_readme() -> None:
    text = README.read_text()
    for key, new in generated().items():
        start, end = section(text, key)
        text = text[:start] + new + text[end:]
    README.write_text(text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", action="store_true", help="only write the README's table from the kept files")
    a = ap.parse_args()
    if not a.table:
        for seed in SEEDS:
            with tempfile.TemporaryDirectory() as work:
                print(f"seed {seed}: {run_seed(seed, Path(work)):.1f} s", flush=True)
    write_readme()
    print(table())
    print(times())
    return 0


if __name__ == "__main__":
    sys.exit(main())
