"""Wall time of each phase in the study's runs, read from the progress bars in its logs (run_study.sh writes
one log per process): writes timings.csv beside this file and prints the seconds per 10,000 steps.

    python docs/reproduction/timings.py [outputs/reproduction/logs]

A finished bar reads `policy: 100%|...| 10000/10000 [36:10<00:00, 4.6step/s, ...]`; its elapsed time is the
phase's wall time in that attempt, over the steps of that attempt (a resumed bar starts at its resume step).
Batched processes train several members per step: their rows carry the member count.
"""

from __future__ import annotations

import csv
import re
import sys
from pathlib import Path

BAR = re.compile(r"(cvae|policy):\s+(\d+)%\|[^|]*\|\s*(\d+)/(\d+) \[([\d:]+)<")
MEMBERS = re.compile(r"batched policy phase: (\d+) members")


def seconds(clock: str) -> int:
    total = 0
    for part in clock.split(":"):
        total = total * 60 + int(part)
    return total


def rows(log: Path) -> list[dict]:
    """One row per finished bar: the last refresh of each bar that reached its total."""
    text = log.read_text(errors="replace").replace("\r", "\n")
    members = MEMBERS.search(text)
    bars: list[list] = []  # each bar: phase, its first step (> 0 when resumed), latest step, total, clock
    for line in text.splitlines():
        m = BAR.search(line)
        if not m:
            continue
        phase, done, total, clock = m.group(1), int(m.group(3)), int(m.group(4)), m.group(5)
        if bars and bars[-1][0] == phase and bars[-1][2] <= done and bars[-1][3] == total:
            bars[-1][2:] = [done, total, clock]  # the same bar, refreshed
        else:
            bars.append([phase, done, done, total, clock])
    out = []
    for phase, first, done, total, clock in bars:
        if done != total or done == first:
            continue  # an interrupted attempt, or nothing left to do
        n = int(members.group(1)) if members and phase == "policy" else 1
        out.append({"process": log.stem, "phase": phase, "steps": done - first, "members": n, "clock": clock,
                    "seconds": seconds(clock),
                    "seconds_per_10k_steps": round(seconds(clock) * 10_000 / (done - first), 1)})
    return out


def main(logs: Path) -> int:
    table = [r for log in sorted(logs.glob("*.log")) if log.name != "study.log" for r in rows(log)]
    path = Path(__file__).resolve().parent / "timings.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["process", "phase", "steps", "members", "clock", "seconds",
                                          "seconds_per_10k_steps"])
        w.writeheader()
        w.writerows(table)
    for phase in ("cvae", "policy"):
        values = sorted(r["seconds_per_10k_steps"] / r["members"] for r in table if r["phase"] == phase)
        if values:
            print(f"{phase}: {len(values)} phases, seconds per 10,000 steps per run: median "
                  f"{values[len(values) // 2]}, range {values[0]}-{values[-1]}")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1] if len(sys.argv) > 1 else "outputs/reproduction/logs")))
