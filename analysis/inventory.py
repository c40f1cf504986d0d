"""What every command prints first and writes beside its results: the run directories found, the
configurations they form, what was left out and why (duplicates included), and the grid jobs that have no
directory."""

from __future__ import annotations

import pandas as pd

from analysis.runs import Metric, RunRecord, SweepGap, paper_row, shown


def runs_frame(runs: list[RunRecord]) -> pd.DataFrame:
    """runs.csv: one row per run directory found: its identity, settings, status, whether it counts and why
    not, its number and its decoder baseline."""
    cols = ["path", "configuration", "config_id", "dataset", "paper_row", "seed", "max_latent_action",
            "epsilon", "setting", "policy_steps", "status", "included", "reason", "duplicate_of", "return",
            "normalized_score", "baseline_return", "baseline_score", "git_commit"]
    return pd.DataFrame([{"path": shown(r.path), "configuration": r.configuration, "config_id": r.config_id,
                          "dataset": r.dataset, "paper_row": paper_row(r.dataset), "seed": r.seed,
                          "max_latent_action": r.mla, "epsilon": r.epsilon, "setting": r.setting,
                          "policy_steps": r.policy_steps, "status": r.status, "included": r.included,
                          "reason": r.reason, "duplicate_of": shown(r.duplicate_of), "return": r.ret,
                          "normalized_score": r.score, "baseline_return": r.baseline[0],
                          "baseline_score": r.baseline[1], "git_commit": r.git_commit} for r in runs],
                        columns=cols)


def configurations_frame(runs: list[RunRecord]) -> pd.DataFrame:
    """configurations.csv: one row per configuration of the counted runs: its settings, seeds and mean
    numbers."""
    cols = ["configuration", "config_id", "dataset", "setting", "max_latent_action", "epsilon",
            "policy_steps", "n", "seeds", "return_mean", "score_mean", "baseline_score_mean", "family"]
    groups: dict[str, list[RunRecord]] = {}
    for r in runs:
        if r.included:
            groups.setdefault(r.configuration, []).append(r)
    rows = []
    for key, rs in sorted(groups.items()):
        r0, scores = rs[0], [r.score for r in rs if r.score is not None]
        base = [r.baseline[1] for r in rs if r.baseline[1] is not None]
        rows.append({"configuration": key, "config_id": r0.config_id, "dataset": r0.dataset,
                     "setting": r0.setting, "max_latent_action": r0.mla, "epsilon": r0.epsilon,
                     "policy_steps": r0.policy_steps,
                     "n": len(rs), "seeds": " ".join(str(s) for s in sorted(r.seed for r in rs)),
                     "return_mean": sum(r.ret for r in rs) / len(rs),
                     "score_mean": sum(scores) / len(scores) if scores else None,
                     "baseline_score_mean": sum(base) / len(base) if base else None, "family": r0.family})
    return pd.DataFrame(rows, columns=cols)


def _gap_lines(gaps: list[SweepGap], show: int) -> list[str]:
    lines = []
    for g in gaps:
        if g.note:
            lines.append(f"  sweep {g.root}: {g.note}")
        elif g.missing:
            lines.append(f"  missing: {len(g.missing)} of the {g.expected} jobs of the sweep in {g.root} "
                         "have no run directory (not launched yet, refused before training, or deleted):")
            for job in g.missing[:show]:
                lines.append("    " + " ".join(o for o in job if not o.startswith(("+sweep=", "sweep="))))
            if len(g.missing) > show:
                lines.append(f"    ... and {len(g.missing) - show} more")
    return lines


def report(runs: list[RunRecord], missing: list[str], metric: Metric, gaps: list[SweepGap] | None = None,
           show: int = 10) -> str:
    """The lines every command prints: what was found, how many configurations the counted runs form, which
    number counts, what was left out and why, and which jobs of a grid sweep have no directory at all."""
    used = [r for r in runs if r.included]
    configs = {r.configuration for r in used}
    lines = [f"runs: {len(runs)} run directories found, {len(used)} used in {len(configs)} configurations "
             f"(settings digest / data fingerprint; runs of one configuration differ only in their seed); "
             f"number per run: {metric.describe()}"]
    lines += [f"  not found: {m}" for m in missing]
    lines += [f"  left out: {r.path} [{r.dataset} seed {r.seed}] {r.reason}" for r in runs if not r.included]
    lines += [f"  warning: {r.path} [{r.dataset} seed {r.seed}] {r.warning}" for r in used if r.warning]
    lines += _gap_lines(gaps or [], show)
    dups = sum(r.duplicate_of is not None for r in runs)
    if dups:
        lines.append(f"  duplicates: {dups} run directories repeat a (configuration, seed) already counted; "
                     "each (configuration, seed) counted once")
    commits: dict[str, set[str]] = {}
    for r in used:
        commits.setdefault(r.config_id, set()).add(str(r.git_commit)[:10])
    for cid, found in sorted(commits.items()):
        if len(found) > 1:  # same settings, different code: pooled as one configuration, but worth knowing
            lines.append(f"  warning: configuration {cid} pools runs of {len(found)} git commits "
                         f"({', '.join(sorted(found))})")
    return "\n".join(lines)
