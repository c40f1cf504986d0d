"""Fingerprints of the reproduction study's datasets, or a comparison with the recorded ones; and the rows of
docs/DATASETS.md's "Measured here" table that quote them.

    python docs/reproduction/fingerprints.py outputs/datasets            # compare with data_fingerprints.json
    python docs/reproduction/fingerprints.py outputs/datasets --write [--log collect_data.log]   # record them
    python docs/reproduction/fingerprints.py --doc docs/DATASETS.md [--check]   # its generated parts

Per file: the SHA-256 of its bytes (differs between collections: the metadata records times and paths), the
SHA-256 over its arrays in sorted key order, and `plas.data.sources.fingerprint` of its qlearning transitions
(the content key the CVAE cache uses). The last two are what two collections should share. --write also
records what the collection was (`collection`: the SAC steps, times, versions, the behaviour point, the SAC
run's evaluations from its state.json where the training run is still there, and with --log, the steps at
which the SAC run was resumed, from the collection's console output), which --rows quotes
(tests/test_reproduction.py checks DATASETS.md against it).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import h5py
import numpy as np

from plas.data.fingerprints import COMPARED, measure
from plas.data.scores import normalized_score

RECORD = Path(__file__).resolve().parent / "data_fingerprints.json"
NAMES = ("hopper-medium-replay", "hopper-medium-small", "hopper-expert-small", "hopper-medium-expert-small")
FINE = "eval.every=1000 expert.max_steps=300000"  # (collect_data.sh: the medium and expert SAC run)
COMMANDS = {
    "hopper-medium-replay": "plas-collect env=hopper level=medium-replay",
    "hopper-medium-small": f"plas-collect env=hopper level=medium size=small {FINE}",
    "hopper-expert-small": f"plas-collect env=hopper level=expert size=small {FINE}",
    "hopper-medium-expert-small": f"plas-collect env=hopper level=medium-expert size=small {FINE}",
}
ABOUT = ("training_run", "agent_training_steps", "behaviour_point", "behaviour_eval_return_mean",
         "medium_target_return", "training_seconds", "collect_seconds", "made_at", "versions")


def _value(v):
    v = v.decode() if isinstance(v, bytes) else v
    v = v.item() if hasattr(v, "item") else v
    if isinstance(v, str) and v[:1] == "{":
        try:
            return json.loads(v)
        except ValueError:
            return v
    return v


def collection(path: Path) -> dict:
    """What the collection was: the file's metadata (ABOUT), its episodes that reach the time limit, and the
    SAC run's deterministic evaluations (step, return) where its training run folder is still there."""
    with h5py.File(path) as f:
        meta = {k: _value(f["metadata"][k][()]) for k in f["metadata"]} if "metadata" in f else {}
        timeouts = int(np.asarray(f["timeouts"][()]).sum()) if "timeouts" in f else None
    out = {k: meta[k] for k in ABOUT if k in meta}
    out["time_limit_episodes"] = timeouts
    state = Path(str(meta.get("training_run", ""))) / "state.json"
    if meta.get("training_run") and state.is_file():
        sac = json.loads(state.read_text())
        out["sac_evaluations"] = [[int(s), round(float(r), 1)] for s, r in sac["evals"]]
        out["sac_medium_step"] = (sac.get("medium") or {}).get("step")
    return out


def resumed_steps(log: Path) -> dict[str, list[int]]:
    """Per SAC run folder, the steps plas-collect resumed it at (its console line '... resuming the SAC run
    in FOLDER at step N'): a resumed SAC run reseeds (seed + N), so its later steps differ from an
    uninterrupted run's."""
    out: dict[str, list[int]] = {}
    for folder, step in re.findall(r"resuming the SAC run in (\S+) at step (\d+)", log.read_text()):
        out.setdefault(folder, []).append(int(step))
    return out


def rows(record: dict) -> list[str]:
    """DATASETS.md's table rows of the recorded files."""
    out = []
    for name in NAMES:
        if name not in record:
            continue
        r, c = record[name], record[name].get("collection", {})
        ret = r["metadata"]["behaviour_return_mean"]
        norm = normalized_score(name, ret)
        limit = c.get("time_limit_episodes")
        episodes = f"{r['metadata']['episodes']:,}" + (f" ({limit} reach the 1000-step limit)"
                                                       if limit else "")
        when = c.get("made_at", "")[:10]
        time = (f"{c['training_seconds']:,.0f} s of SAC training ({c['agent_training_steps']:,} steps, "
                f"{c.get('behaviour_point', '')}), {c['collect_seconds']:,.0f} s in all"
                if isinstance(c.get("training_seconds"), (int, float))
                else f"the two files above, concatenated; {c['collect_seconds']:,.0f} s")
        if c.get("sac_resumed_at"):
            time += (f"; its SAC run was stopped and resumed at step "
                     f"{', '.join(f'{n:,}' for n in c['sac_resumed_at'])}")
        out.append(f"| {name} | `{COMMANDS[name]}` | {r['rows']:,} | {episodes} | {ret:.1f} ({norm:.1f}) | "
                   f"{time} (under the lock, {when}) |")
    return out


def _steps(evals: list, first: int, last: int) -> str:
    return ", ".join(f"{r:.0f}" for s, r in evals if first <= s <= last)


def before_medium(c: dict) -> list:
    """A SAC run's evaluations (step, return) before its medium point."""
    step = c.get("sac_medium_step") or c["agent_training_steps"]
    return [(s, r) for s, r in c.get("sac_evaluations", []) if s < step]


def jump(c: dict) -> str:
    """What a SAC run's evaluations did before its medium point: the best of them, and the last one before the
    point (a return that jumps past the target between two evaluations leaves no evaluated policy near it)."""
    before = before_medium(c)
    if not before:
        return ""
    best = max(before, key=lambda e: e[1])
    best_norm = normalized_score("hopper-medium", best[1])
    last = ("it was also the last" if best == before[-1]
            else f"the last was {before[-1][1]:.0f} (step {before[-1][0]:,})")
    return (f"; none of its {len(before)} evaluations before it reached the target: the best was "
            f"{best[1]:.0f} (normalised {best_norm:.1f}, step {best[0]:,}), and {last}")


def jumped(c: dict) -> bool:
    """Whether the run's return went from below the medium target to more than twice it in one evaluation."""
    before = [r for _, r in before_medium(c)]
    target = c["medium_target_return"]
    return bool(before) and max(before) < target and c["behaviour_eval_return_mean"] > 2 * target


def sac_paragraph(record: dict) -> str:
    """What the two SAC runs did: the default one up to its medium point (the medium-replay file), the one
    evaluated every 1,000 steps to its medium point and on to its expert (the other files)."""
    replay, medium, expert = (record[n] for n in ("hopper-medium-replay", "hopper-medium-small",
                                                  "hopper-expert-small"))
    r, m, c = replay["collection"], medium["collection"], expert["collection"]

    def norm(value: float) -> str:
        return f"{normalized_score('hopper-medium', value):.1f}"

    def met(run: dict) -> str:
        v = run["behaviour_eval_return_mean"]
        return f"{run['agent_training_steps']:,} steps, with {v:.1f} (normalised {norm(v)}){jump(run)}"

    expert_eval = c["behaviour_eval_return_mean"]
    medium_ret, expert_ret = (f["metadata"]["behaviour_return_mean"] for f in (medium, expert))
    near_expert = ("Both runs' returns jumped past the target between two evaluations, from below it to "
                   "more than twice it, so under the lock neither run has an evaluated policy near a third "
                   "of the expert, and this `medium` is a near-expert policy: its"
                   if jumped(r) and jumped(m) else "Its")
    return (
        "The default SAC run's deterministic evaluations (5 episodes every 5,000 steps) were "
        f"{_steps(r.get('sac_evaluations', []), 0, r['agent_training_steps'])}: it first met the medium "
        f"target ({r['medium_target_return']:.0f}, REF_MAX / 3) at {met(r)}, and its replay data up to there "
        f"is hopper-medium-replay. The run evaluated every 1,000 steps first met it at {met(m)}. "
        f"{near_expert} stochastic rollouts (hopper-medium-small) average {medium_ret:.1f} "
        f"({norm(medium_ret)}), where D4RL's recipe aims at about 33. Trained on, its expert is the policy "
        f"at {c['agent_training_steps']:,} steps ({c['behaviour_point']}; D4RL's experts trained far "
        f"longer), evaluated at {expert_eval:.1f} ({norm(expert_eval)}); its rollouts (hopper-expert-small) "
        f"average {expert_ret:.1f} ({norm(expert_ret)}), {c['time_limit_episodes']} of "
        f"{expert['metadata']['episodes']} episodes reaching the time limit.")


def generated(record: dict) -> dict[str, str]:
    """DATASETS.md's parts made from the record, by marker name."""
    head = ("| file | command | transitions | episodes | behaviour return (normalised) | time |\n"
            "|---|---|---|---|---|---|\n")
    return {"collections": head + "\n".join(rows(record)), "sac-run": sac_paragraph(record)}


def write_doc(doc: Path, record: dict, check: bool) -> int:
    """Rewrite (or with check, compare) the parts between `<!-- fingerprints:NAME -->` and
    `<!-- /fingerprints:NAME -->` in doc."""
    text = new = doc.read_text()
    for name, body in generated(record).items():
        pattern = re.compile(rf"(<!-- fingerprints:{name} -->\n).*?(\n<!-- /fingerprints:{name} -->)", re.S)
        if not pattern.search(new):
            print(f"{doc}: no <!-- fingerprints:{name} --> part", file=sys.stderr)
            return 1
        new = pattern.sub(lambda m, body=body: m.group(1) + body + m.group(2), new)
    if check:
        if new != text:
            print(f"{doc}: its generated parts differ from {RECORD.name}'s", file=sys.stderr)
        return int(new != text)
    doc.write_text(new)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, nargs="?")
    ap.add_argument("--write", action="store_true", help=f"record the fingerprints in {RECORD.name}")
    ap.add_argument("--rows", action="store_true", help="print DATASETS.md's rows from the record")
    ap.add_argument("--doc", type=Path, help="rewrite this document's generated parts from the record")
    ap.add_argument("--check", action="store_true", help="with --doc: write nothing, exit 1 if they differ")
    ap.add_argument("--log", type=Path, help="with --write: the collection's console output (the SAC run's "
                                             "resumes)")
    a = ap.parse_args()
    if a.doc is not None:
        return write_doc(a.doc, json.loads(RECORD.read_text()), a.check)
    if a.rows:
        print("\n".join(rows(json.loads(RECORD.read_text()))))
        return 0
    if a.folder is None:
        ap.error("a folder of datasets is needed (or --rows)")
    files = {n: a.folder / f"{n}.hdf5" for n in NAMES if (a.folder / f"{n}.hdf5").is_file()}
    found = {n: measure(p) for n, p in files.items()}
    if a.write:
        record = {n: {**found[n], "collection": collection(p)} for n, p in files.items()}
        if a.log is not None:
            resumed = resumed_steps(a.log)
            for entry in record.values():
                c = entry["collection"]
                if "training_run" in c:  # (the next level's command continues the run from its medium
                    # point by design: not a stop)
                    c["sac_resumed_at"] = [n for n in resumed.get(c["training_run"], [])
                                           if n != c.get("sac_medium_step")]
        RECORD.write_text(json.dumps(record, indent=1) + "\n")
        return 0
    recorded = json.loads(RECORD.read_text())
    same = True
    for name, now in found.items():
        ok = {k: now[k] == recorded[name][k] for k in COMPARED}
        same &= all(ok.values())
        print(f"{name}: " + ", ".join(f"{k} {'same' if v else 'DIFFERENT'}" for k, v in ok.items()))
    return 0 if same and found else 1


if __name__ == "__main__":
    sys.exit(main())
