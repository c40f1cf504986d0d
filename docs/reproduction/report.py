"""The reproduction study's statistics, claims and verdicts, generated from its committed runs:

    python docs/reproduction/report.py [--runs docs/reproduction/runs]
        [--out docs/reproduction/analysis/report] [--readme docs/reproduction/README.md] [--check]

It reads every run below --runs (analysis.runs: completed runs, duplicates counted once), groups them into
cells (dataset, max latent action, epsilon: one configuration each, else it stops and names them), and writes
to --out: cells.csv / cells.md (per-seed values, mean, sd), comparisons.csv / comparisons.md (paired by seed:
analysis.paired), claims.csv / claims.md (the appendix's claims, verbatim with their line in
/work/shared/paper/plas_appendix.txt, checked against appendix_lines.txt, its quoted lines; each with a
verdict computed by the rules in RULES) and numbers.json
(every number a README may quote inline). With --readme it rewrites the README's generated parts, each between
`<!-- report:KEY -->` and `<!-- /report:KEY -->` (KEY: a fragment name such as `claims`, or a key of
numbers.json); with --check it writes nothing and exits 1 when a generated part or file differs from what the
runs give (tests/test_reproduction.py)."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from dataclasses import asdict
from pathlib import Path

import pandas as pd

from analysis import paired, paper
from analysis.evals import BadEvals, number
from analysis.runs import Metric, load_runs, paper_row

HERE = Path(__file__).resolve().parent
ALPHA, POWER, CONFIDENCE = 0.05, 0.8, 0.95
METRICS = ("final", "last-k")  # the run's final evaluation; the mean of its last eval.last_k (summary.json)
# The appendix's default max latent action (lines 380-382): 0.5 for these two, 2 for every other dataset.
DEFAULT_MLA = {"hopper-medium-replay": 0.5, "halfcheetah-medium-expert": 0.5}
LATENT_P_EPSILON = 0.05  # Tables 2-3's Latent+P (DEPARTURES.md, sweeps: the original code's README value)

SUPPORTED, CONTRADICTED, NO_EFFECT, NOT_TESTABLE = ("supported", "contradicted", "no effect detected",
                                                    "not testable here")
RULES = {
    "directional": "Each comparison is a two-sided paired t-test by seed (one-sample against the data's "
                   "behaviour), Holm-adjusted within the claim's family of comparisons. **supported**: every "
                   "comparison the claim needs differs in the claimed direction at adjusted p < 0.05; "
                   "**contradicted**: at least one differs against the claimed direction at adjusted "
                   "p < 0.05; **no effect detected**: neither (the smallest difference 5 seeds detect is in "
                   "the statistics); **not testable here**: the runs hold no comparison the claim needs.",
    "no-significant-gain": "The claim says the gain is not significant, which no test can support without an "
                           "equivalence margin (the appendix gives none): **contradicted** if the gain is "
                           "significant (adjusted p < 0.05, positive) on more than half of the datasets "
                           "tested, or the perturbation is significantly worse on every one of them (it "
                           "never 'improves'); otherwise **no effect detected**, never 'consistent'.",
    "usually": "'usually': **supported** if the comparison is significant (adjusted p < 0.05) in the claimed "
               "direction on more than half of the datasets tested; **contradicted** if significant against "
               "it on more than half; otherwise **no effect detected**.",
    "untestable": "**not testable here**: what the claim needs was not run in this study (said per claim).",
}


class ReportError(Exception):
    """The runs do not make a study: the message is the one line the script exits with."""


# ---------------------------------------------------------------------------------------------------------
# cells: one configuration per (dataset, max latent action, epsilon), its value per seed for both metrics


def load_cells(runs_dir: Path) -> pd.DataFrame:
    """One row per counted run: dataset, paper row, mla, epsilon, seed, configuration, CVAE, the final and the
    last-k normalised score, BC (ours) and the data's behaviour score(s)."""
    if not runs_dir.is_dir():
        raise ReportError(f"runs folder '{runs_dir}' does not exist")
    rows: dict[Path, dict] = {}
    runs, _ = load_runs([runs_dir], Metric("final"))  # last-k: the summary's own number, as analysis reads it
    # a study counts every run it committed: a broken one is an error, not a gap; the same configuration and
    # seed twice (Figure 7's epsilon 0 run again beside Figure 6's) counts once, as analysis counts it
    left_out = [r for r in runs if not r.included and r.duplicate_of is None]
    if left_out:
        raise ReportError(f"{len(left_out)} run director{'ies' if len(left_out) > 1 else 'y'} below "
                          f"'{runs_dir}' not counted, first {left_out[0].path}: {left_out[0].reason}")
    for r in runs:
        behaviour = (r.summary.get("data_behaviour") or {}).get("normalized_scores") or []
        rows[r.path] = {"dataset": r.dataset, "paper_row": paper_row(r.dataset), "mla": r.mla,
                        "epsilon": r.epsilon or 0.0, "seed": r.seed, "configuration": r.configuration,
                        "config_id": r.config_id, "cvae_key": r.summary.get("cvae_key"),
                        "policy_steps": r.policy_steps, "bc": r.baseline[1],
                        "behaviour": tuple(float(b) for b in behaviour), "path": str(r.path),
                        "commit": (r.summary.get("provenance") or {}).get("git_commit"),
                        "dirty": (r.summary.get("provenance") or {}).get("git_dirty"),
                        "packages": json.dumps((r.summary.get("provenance") or {}).get("packages"),
                                               sort_keys=True),
                        "final": r.score, "last-k": number(r.summary.get("last_k_normalized_score"))}
    if not rows:
        raise ReportError(f"no counted run below '{runs_dir}'")
    df = pd.DataFrame(list(rows.values()))
    if df[list(METRICS)].isna().any().any():
        bad = df[df[list(METRICS)].isna().any(axis=1)].path.iloc[0]
        raise ReportError(f"run '{bad}' has no final or last-k normalised score")
    many = df.groupby(["dataset", "mla", "epsilon"]).configuration.nunique()
    if (many > 1).any():
        (ds, mla, eps), _ = next(iter(many[many > 1].items()))
        ids = sorted(df[(df.dataset == ds) & (df.mla == mla) & (df.epsilon == eps)].config_id.unique())
        raise ReportError(f"cell {ds}, mla {mla:g}, epsilon {eps:g} has {len(ids)} configurations "
                          f"({', '.join(ids)}): give the runs of one edition of the study")
    return df.sort_values(["dataset", "mla", "epsilon", "seed"]).reset_index(drop=True)


def cell_name(mla: float, eps: float) -> str:
    return f"mla {mla:g}" + (f", eps {eps:g}" if eps else "")


def cell_table(df: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for (ds, mla, eps), g in df.groupby(["dataset", "mla", "epsilon"], sort=True):
        for metric in METRICS:
            v = g[metric]
            rows.append({"dataset": ds, "cell": cell_name(mla, eps), "metric": metric, "n": len(v),
                         "mean": v.mean(), "sd": v.std(ddof=1) if len(v) > 1 else math.nan,
                         "seeds": ", ".join(str(s) for s in g.seed),
                         "values": ", ".join(f"{x:.1f}" for x in v),
                         "policy_steps": int(g.policy_steps.iloc[0]),
                         "configuration": g.configuration.iloc[0]})
        base = g.drop_duplicates(["cvae_key", "seed"]).bc.dropna()  # one per CVAE: the runs share its decoder
        if eps == 0 and mla == DEFAULT_MLA.get(g.paper_row.iloc[0], 2.0) and len(base):
            rows.append({"dataset": ds, "cell": "BC (ours)", "metric": "either", "n": len(base),
                         "mean": base.mean(), "sd": base.std(ddof=1) if len(base) > 1 else math.nan,
                         "seeds": ", ".join(str(s) for s in g.drop_duplicates(["cvae_key", "seed"]).seed),
                         "values": ", ".join(f"{x:.1f}" for x in base),
                         "policy_steps": 0, "configuration": g.configuration.iloc[0]})
    return pd.DataFrame(rows)


# ---------------------------------------------------------------------------------------------------------
# comparisons: a - b paired by seed (the same seed: the same CVAE and the same evaluation start states)


def _pair(a: pd.DataFrame, b: pd.DataFrame, metric: str, b_col: str | None = None) -> tuple[list, list, list]:
    seeds = sorted(set(a.seed) & set(b.seed))
    av = [float(a[a.seed == s][metric].iloc[0]) for s in seeds]
    bv = [float(b[b.seed == s][b_col or metric].iloc[0]) for s in seeds]
    return seeds, av, bv


def _cell(df: pd.DataFrame, ds: str, mla: float, eps: float) -> pd.DataFrame:
    return df[(df.dataset == ds) & (df.mla == mla) & (df.epsilon == eps)]


def comparisons(df: pd.DataFrame) -> pd.DataFrame:
    """Every comparison the study's claims use, for both metrics, with its family (the claims' Holm
    families)."""
    specs = []  # (family, dataset, a label, b label, a frame, b frame or None, b column / constant)
    for ds in sorted(df.dataset.unique()):
        d = df[df.dataset == ds]
        row = d.paper_row.iloc[0]
        mla = DEFAULT_MLA.get(row, 2.0)
        latent = _cell(df, ds, mla, 0.0)
        if latent.empty:
            continue
        others = sorted(m for m in d[d.epsilon == 0].mla.unique() if m != mla)
        for m in others:  # Figure 6: the default against every other max latent action
            specs.append(("figure6", ds, cell_name(mla, 0), cell_name(m, 0), latent, _cell(df, ds, m, 0.0),
                          None))
        eps = sorted(e for e in d[d.mla == mla].epsilon.unique() if e)
        for e in eps:  # Figure 7 and the tables' Latent+P: every epsilon against the latent policy alone
            fam = "latent+p" if math.isclose(e, LATENT_P_EPSILON) else "figure7"
            specs.append((fam, ds, cell_name(mla, e), cell_name(mla, 0), _cell(df, ds, mla, e), latent, None))
        if latent.bc.notna().all():
            specs.append(("bc", ds, cell_name(mla, 0), "BC (ours)", latent, latent, "bc"))
        behaviour = latent.behaviour.iloc[0]
        for i, b in enumerate(behaviour):
            label = "behaviour" + (f" (source file {i + 1} of {len(behaviour)})" if len(behaviour) > 1
                                   else "")
            specs.append(("behaviour", ds, cell_name(mla, 0), label, latent, None, b))
    rows = []
    for family, ds, a_label, b_label, a, b, col in specs:
        for metric in METRICS:
            if b is None:
                seeds, av, bv = sorted(a.seed), list(a.sort_values("seed")[metric]), float(col)
                test = "one-sample t (against the data's behaviour)"
            else:
                seeds, av, bv = _pair(a, b, metric, col)
                test = "paired t by seed"
            shared = b is not None and col is None and all(
                a[a.seed == s].cvae_key.iloc[0] == b[b.seed == s].cvae_key.iloc[0] for s in seeds)
            c = paired.compare(av, bv, CONFIDENCE, ALPHA, POWER)
            rows.append({"family": family, "dataset": ds, "a": a_label, "b": b_label, "metric": metric,
                         "test": test, "seeds": " ".join(map(str, seeds)),
                         "same_cvae": "yes" if shared or col == "bc" else ("" if b is None else "no"),
                         "diffs": " ".join(f"{x:+.2f}" for x in
                                           (pd.Series(av) - (pd.Series(bv) if b is not None else bv))),
                         **asdict(c)})
    out = pd.DataFrame(rows)
    if out.empty:
        raise ReportError("the runs hold no comparison (no dataset with its default Latent cell)")
    # Holm within each claim's family, per metric (Figure 6: the three rivals of 0.5; the others: over the
    # datasets, or over the epsilons of one dataset for Figure 7)
    out["p_holm"] = math.nan
    for _, g in out.groupby(["family", "metric"]):
        out.loc[g.index, "p_holm"] = paired.holm(g.p_t)
    return out


# ---------------------------------------------------------------------------------------------------------
# claims: quoted from the appendix, each with the comparisons that test it and its verdict rule

APPENDIX = Path("/work/shared/paper/plas_appendix.txt")  # the project's copy of the paper's appendix
# The appendix's lines the claims quote, each as "<line number>\t<the line verbatim>", committed beside this
# script so that the report rebuilds in any clone (tests/test_reproduction.py compares them with APPENDIX)
EXCERPT = HERE / "appendix_lines.txt"
APPENDIX_TEXT = [""]  # the text read by fragments()


def read_appendix(path: Path) -> str:
    """The appendix's text, line for line; from the excerpt (EXCERPT's format) the quoted lines at their
    places and every other line empty."""
    text = path.read_text()
    if path.suffix != ".txt" or not all(re.match(r"\d+\t", x) for x in text.splitlines() if x):
        return text
    lines: dict[int, str] = {}
    for x in text.splitlines():
        if x:
            number, _, line = x.partition("\t")
            lines[int(number)] = line
    return "\n".join(lines.get(i, "") for i in range(1, max(lines) + 1)) + "\n"


def excerpt(text: str) -> str:
    """EXCERPT's content from the appendix's full text: the lines the claims quote."""
    lines = text.splitlines()
    used = sorted({i for _, (first, last), *_ in CLAIMS for i in range(first, last + 1)})
    return "".join(f"{i}\t{lines[i - 1]}\n" for i in used)
CLAIMS = [
    # (id, first and last line in APPENDIX, the words, rule, family, direction, what is tested / why not)
    ("max-latent-action", (144, 145), "In hopper-medium-replay and halfcheetah-medium-expert, 0.5 works the "
     "best.", "directional", "figure6", +1,
     "the hopper-medium-replay half: 0.5 against 1, 2 and 3, paired by seed (halfcheetah not run)"),
    ("two-works-well", (145, 145), "In most cases, 2 works well.", "untestable", None, 0,
     "one dataset's Figure 6 row, and 'works well' has no criterion"),
    ("perturbation-not-significant", (161, 162),
     "In most cases, the addition of perturbation layer sometimes improves the performance, but not "
     "significant.", "no-significant-gain", "latent+p", +1,
     "Latent+P (epsilon 0.05) against Latent, on every dataset with both"),
    ("large-epsilon-drops", (162, 163), "With a large ϵ higher than a certain value, the performance usually "
     "drops.", "usually", "figure7-largest", -1,
     "the largest epsilon run against epsilon 0, on every dataset with a Figure 7 row"),
    ("table3-medium-replay-perturbation", (71, 71), "hopper-medium-replay	33.7	0.6	33.1	27.9	51.9",
     "directional", "latent+p-medium-replay", +1,
     "Table 3's largest perturbation effect (Latent+P 51.9 against Latent 27.9): the sign of Latent+P - "
     "Latent (epsilon 0.05) on hopper-medium-replay"),
    ("good-performance", (34, 35),
     "Our method consistently achieves good performance especially on medium-expert and medium-replay "
     "datasets.", "untestable", None, 0,
     "a comparison with BEAR, BRAC-v and BCQ, none of which was run here; Latent against BC (ours) and the "
     "data's behaviour is in the statistics as context, not as a verdict on this claim"),
    ("walker2d-random-unstable", (147, 147), "Note that all the experiments for walker2d-random are unstable",
     "untestable", None, 0, "walker2d-random was not run"),
]
LABEL = re.compile(r"^\s*\d{3} ")  # the appendix's own line numbers, printed at the start of its lines


def quoted(text: str, lines: tuple[int, int]) -> tuple[str, str]:
    """The appendix's lines first..last as one line of text without its own line numbers, twice: a word
    broken at a line end ("per-" / "formance") joined with and without its hyphen."""
    part = [LABEL.sub("", x).strip() for x in text.splitlines()[lines[0] - 1:lines[1]]]
    kept = dropped = ""
    for i, x in enumerate(part):
        broken = i > 0 and part[i - 1].endswith("-")
        kept += ("" if broken or not i else " ") + x
        dropped = (dropped[:-1] if broken else dropped + (" " if i else "")) + x
    return kept, dropped


def check_quotes(text: str) -> None:
    """Every claim's words stand on its lines of the appendix, verbatim (up to a hyphen at a line break)."""
    for cid, lines, words, *_ in CLAIMS:
        if lines[1] > len(text.splitlines()) or not any(words in q for q in quoted(text, lines)):
            raise ReportError(f"claim '{cid}': its words are not on lines {lines[0]}-{lines[1]} of the "
                              "appendix")


def appendix_labels(text: str, lines: tuple[int, int]) -> str:
    """The appendix's own numbering of those lines, where it prints one."""
    got = [m.group(0).strip() for x in text.splitlines()[lines[0] - 1:lines[1]] if (m := LABEL.match(x))]
    return "-".join(dict.fromkeys([got[0], got[-1]])) if got else ""


def _family(comps: pd.DataFrame, family: str, metric: str) -> pd.DataFrame:
    c = comps[comps.metric == metric]
    if family == "figure7-largest":  # the largest epsilon of each dataset's Figure 7 row against 0
        f7 = c[c.family.isin(["figure7", "latent+p"])]
        f7 = f7[f7.dataset.isin(c[c.family == "figure7"].dataset)]
        if f7.empty:
            return f7
        eps = f7.a.str.extract(r"eps ([0-9.]+)")[0].astype(float)
        keep = f7.assign(_e=eps).sort_values("_e").groupby("dataset").tail(1)
        keep = keep.drop(columns="_e").copy()
        keep["p_holm"] = paired.holm(keep.p_t)
        return keep
    if family == "latent+p-medium-replay":
        f = c[c.a.str.endswith(f"eps {LATENT_P_EPSILON:g}")
              & c.dataset.map(lambda d: paper_row(d) == "hopper-medium-replay")]
        return f.assign(p_holm=f.p_t)
    if family == "latent+p":
        f = c[c.a.str.endswith(f"eps {LATENT_P_EPSILON:g}")].copy()
        f["p_holm"] = paired.holm(f.p_t)
        return f
    return c[c.family == family]


def verdict(rule: str, fam: pd.DataFrame, direction: int) -> str:
    """The verdict of a claim from its comparisons (RULES)."""
    if rule == "untestable" or fam.empty or fam.p_holm.isna().all():
        return NOT_TESTABLE
    sig = fam.p_holm < ALPHA
    up, down = sig & (fam.mean_diff > 0), sig & (fam.mean_diff < 0)
    want, against = (up, down) if direction > 0 else (down, up)
    if rule == "directional":
        if against.any():
            return CONTRADICTED
        return SUPPORTED if want.all() else NO_EFFECT
    if rule == "no-significant-gain":
        return CONTRADICTED if up.sum() > len(fam) / 2 or down.all() else NO_EFFECT
    if rule == "usually":
        if want.sum() > len(fam) / 2:
            return SUPPORTED
        return CONTRADICTED if against.sum() > len(fam) / 2 else NO_EFFECT
    raise ValueError(f"unknown verdict rule '{rule}'")


def claims(comps: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for cid, lines, words, rule, family, direction, tested in CLAIMS:
        row = {"claim": cid, "lines": "-".join(dict.fromkeys(map(str, lines))),
               "appendix_numbering": appendix_labels(APPENDIX_TEXT[0], lines), "words": words, "rule": rule,
               "tested": tested}
        for metric in METRICS:
            fam = _family(comps, family, metric) if family else comps.iloc[0:0]
            row[f"verdict {metric}"] = verdict(rule, fam, direction)
            row[f"evidence {metric}"] = "; ".join(
                f"{r.dataset}: {r.a} - {r.b} {r.mean_diff:+.1f} [{r.ci_low:+.1f}, {r.ci_high:+.1f}], "
                f"p {_p(r.p_t)} (Holm {_p(r.p_holm)})" for r in fam.itertuples())
        rows.append(row)
    return pd.DataFrame(rows)


# ---------------------------------------------------------------------------------------------------------
# the README's fragments


def _p(p: float) -> str:
    return "n/a" if p != p else ("< 0.001" if p < 0.001 else f"{p:.3f}")


def _f(x: float, sign: bool = False) -> str:
    return "" if x != x else (f"{x:+.1f}" if sign else f"{x:.1f}")


def _md(df: pd.DataFrame) -> str:
    return df.astype(str).to_markdown(index=False, disable_numparse=True) + "\n"


def cells_md(cells: pd.DataFrame) -> str:
    show = cells.assign(**{"mean ± sd": [f"{m:.1f}" + (f" ± {s:.1f}" if s == s else "")
                                         for m, s in zip(cells["mean"], cells["sd"], strict=True)]})
    return _md(show[["dataset", "cell", "metric", "n", "mean ± sd", "seeds", "values"]]
               .rename(columns={"values": "per seed"}))


def comparisons_md(comps: pd.DataFrame) -> str:
    show = pd.DataFrame({
        "dataset": comps.dataset, "a - b": comps.a + " - " + comps.b, "metric": comps.metric,
        "test": comps.test, "family": comps.family, "same CVAE": comps.same_cvae,
        "n": comps.n, "differences": comps.diffs,
        "mean [95% CI]": [f"{m:+.2f} [{lo:+.2f}, {hi:+.2f}]" if lo == lo else f"{m:+.2f}"
                          for m, lo, hi in zip(comps.mean_diff, comps.ci_low, comps.ci_high, strict=True)],
        "t (df)": [f"{t:.2f} ({d})" if t == t else "" for t, d in zip(comps.t, comps.df, strict=True)],
        "p (t)": comps.p_t.map(_p), "p Holm": comps.p_holm.map(_p),
        "p sign-flip (floor)": [f"{_p(p)} ({f:.3f})"
                                for p, f in zip(comps.p_exact, comps.p_floor, strict=True)],
        "detectable": comps.mde.map(lambda x: _f(x))})
    return _md(show)


def claims_md(cl: pd.DataFrame) -> str:
    show = pd.DataFrame({
        "appendix": [f"\"{w}\" (line{'s' if '-' in ln else ''} {ln}" + (f"; printed {a}" if a else "") + ")"
                     for w, ln, a in zip(cl.words.str.replace("\t", " "), cl.lines, cl.appendix_numbering,
                                         strict=True)],
        "rule": cl.rule,
        "tested": cl.tested, "verdict (final)": cl["verdict final"], "verdict (last-k)": cl["verdict last-k"],
        "evidence (final)": cl["evidence final"]})
    return _md(show)


def _ms(v: pd.Series) -> str:
    return "" if not len(v) else f"{v.mean():.1f}" + (f" ± {v.std(ddof=1):.1f}" if len(v) > 1 else "")


def rows_md(df: pd.DataFrame, metric: str = "final") -> str:
    """The table rows as the README shows them: per dataset the data's behaviour, BC (ours), Latent and
    Latent+P (mean ± sd over seeds) beside the paper's Table 3 numbers."""
    ref = paper.load("table3")
    out = []
    for ds in sorted(df.dataset.unique()):
        d = df[df.dataset == ds]
        row = d.paper_row.iloc[0]
        mla = DEFAULT_MLA.get(row, 2.0)
        latent, lp = _cell(df, ds, mla, 0.0), _cell(df, ds, mla, LATENT_P_EPSILON)
        if latent.empty:
            continue
        base = latent.drop_duplicates(["cvae_key", "seed"]).bc.dropna()
        out.append({"dataset (data made here)": f"{row} (`{ds}`)",
                    "behaviour": " / ".join(f"{b:.1f}" for b in latent.behaviour.iloc[0]),
                    "max latent action": f"{mla:g}", "BC (ours)": _ms(base), "Latent": _ms(latent[metric]),
                    f"Latent+P (eps {LATENT_P_EPSILON:g})": _ms(lp[metric]),
                    "seeds": str(len(latent)),
                    "paper Latent": _f(ref.at[row, "Latent"]) if row in ref.index else "",
                    "paper Latent+P": _f(ref.at[row, "Latent+P"]) if row in ref.index else ""})
    return _md(pd.DataFrame(out))


def sweep_md(df: pd.DataFrame, swept: str, metric: str = "final") -> str:
    """A Figure 6 (swept 'mla', at epsilon 0) or Figure 7 (swept 'epsilon', at the default max latent
    action) row per dataset: mean ± sd and the per-seed values at every value run."""
    out = []
    for ds in sorted(df.dataset.unique()):
        d = df[df.dataset == ds]
        mla = DEFAULT_MLA.get(d.paper_row.iloc[0], 2.0)
        d = d[d.epsilon == 0] if swept == "mla" else d[d.mla == mla]
        if d[swept].nunique() < 2 or (swept == "epsilon"  # a Figure 7 row, not only the tables' Latent+P
                                      and set(d.epsilon) <= {0.0, LATENT_P_EPSILON}):
            continue
        for name, f in (("mean ± sd", _ms), ("per seed", lambda v: ", ".join(f"{x:.1f}" for x in v))):
            row = {"dataset": ds, swept.replace("mla", "max latent action"): name}
            row.update({f"{v:g}": f(g.sort_values("seed")[metric]) for v, g in d.groupby(swept)})
            out.append(row)
    return _md(pd.DataFrame(out).fillna("")) if out else "(not run)\n"


def attempts(evals: pd.DataFrame) -> list[float]:
    """A run's wall seconds per attempt, from its eval.csv: `wall_seconds` counts from the start of the
    process that made the row, so it falls where a resumed attempt's rows begin (rows before the checkpoint
    it resumed from keep the earlier attempt's times). Each attempt's time is its last row's: the time a kill
    cut short after an attempt's last evaluation (at most eval.every steps) is not in it."""
    out: list[float] = []
    last = -1.0
    for w in evals.wall_seconds.astype(float):
        if w < last:
            out.append(last)
        last = w
    return out + ([last] if last >= 0 else [])


def part_times(runs_dir: Path, df: pd.DataFrame) -> pd.DataFrame:
    """One row per part (one plas-batched process: the folder holding its members' directories): its runs,
    the attempts it took and its wall time (the largest member's sum over attempts: members run together)."""
    rows = []
    for folder, g in df.assign(part=[str(Path(p).parent) for p in df.path]).groupby("part"):
        per_run = [attempts(pd.read_csv(Path(p) / "eval.csv")) for p in g.path]
        rows.append({"part": str(Path(folder).resolve().relative_to(runs_dir.resolve())), "runs": len(g),
                     "attempts": max(len(a) for a in per_run),
                     "hours": max(sum(a) for a in per_run) / 3600})
    return pd.DataFrame(rows).sort_values("part").reset_index(drop=True)


# run_study.sh's kinds of part: (name prefix, folder of runs/ from the rest of the name, members)
KINDS = (("figure6-seed", "figure6/seed{}", 4),
         ("table-medium-expert-b-", "tables/hopper-medium-expert-b/epsilon{}", 5),
         ("table-medium-", "tables/hopper-medium/epsilon{}", 5), ("figure7-", "figure7/epsilon{}", 5))


def planned_parts(script: Path) -> list[tuple[str, str, int]]:
    """The parts run_study.sh runs (its PARTS list), each with the folder of runs/ it writes and its number of
    members: a Figure 6 part is one seed's 4 max latent actions, a table or Figure 7 part the 5 seeds."""
    m = re.search(r"^PARTS=\((.*?)\)", script.read_text(), re.S | re.M)
    if m is None:
        raise ReportError(f"{script}: no PARTS=(...) list, so the parts it runs are unknown")
    out = []
    for name in m.group(1).split():
        for prefix, folder, members in KINDS:
            if name.startswith(prefix):
                out.append((name, folder.format(name[len(prefix):]), members))
                break
        else:
            raise ReportError(f"{script}: part '{name}' is none of the kinds report.py knows")
    return out


def parts_md(runs_dir: Path, df: pd.DataFrame, script: Path) -> tuple[str, list[str]]:
    """Every part run_study.sh plans, with how many of its runs are committed: (the table, the parts not
    in)."""
    root = runs_dir.resolve()
    held = pd.Series([str(Path(p).resolve().parent.relative_to(root)) for p in df.path]).value_counts()
    rows, missing = [], []
    for name, folder, members in planned_parts(script):
        n = int(held.get(folder, 0))
        rows.append({"part (run_study.sh)": name, "folder of runs/": folder, "runs": f"{n} of {members}",
                     "committed": "yes" if n == members else "no"})
        if n != members:
            missing.append(name)
    return _md(pd.DataFrame(rows)), missing


def _quarter_scores(evals: pd.DataFrame, steps: int) -> tuple[pd.Series, pd.Series]:
    """A run's normalised scores at the evaluations in the third quarter of its policy steps (steps/2,
    3 steps/4] and in the last (3 steps/4, steps]: at 100,000 steps, 55k-75k and 80k-100k."""
    st, score = evals.step.astype(float), evals.normalized_score.astype(float)
    return score[(st > steps / 2) & (st <= 3 * steps / 4)], score[(st > 3 * steps / 4) & (st <= steps)]


def quarters(evals: pd.DataFrame, steps: int) -> tuple[float, float]:
    """A run's mean normalised score over its third and its last quarter (_quarter_scores)."""
    third, last = _quarter_scores(evals, steps)
    return (float(third.mean()) if len(third) else math.nan, float(last.mean()) if len(last) else math.nan)


def last_quarter_sd(evals: pd.DataFrame, steps: int) -> float:
    """How much a run's score moves from one evaluation to the next late in training: the sample sd of its
    evaluations in the last quarter (NaN with fewer than two)."""
    last = _quarter_scores(evals, steps)[1]
    return float(last.std(ddof=1)) if len(last) > 1 else math.nan


def convergence(df: pd.DataFrame) -> pd.DataFrame:
    """Per cell: whether its runs still moved over the last quarter of training, from each run's mean score in
    the last quarter against its own third quarter (a paired t-test over the cell's runs, the pairs being
    one run's two quarters). 'rising' / 'falling' where the 95% interval of the change excludes 0, 'no
    trend detected' where it does not (which is not evidence of convergence: the interval's width says how
    large a trend could have gone unseen), 'one run' without an interval."""
    rows = []
    for (ds, mla, eps), g in df.groupby(["dataset", "mla", "epsilon"]):
        evals = [(pd.read_csv(Path(path) / "eval.csv"), int(steps))
                 for path, steps in zip(g.path, g.policy_steps, strict=True)]
        pairs = [quarters(e, steps) for e, steps in evals]
        swing = [x for x in (last_quarter_sd(e, steps) for e, steps in evals) if x == x]
        curve = pd.concat([e[["step", "normalized_score"]] for e, _ in evals]).groupby("step")
        curve = curve.normalized_score
        curve = curve.mean()[curve.count() == len(evals)]  # the mean over the cell's runs, where all have one
        pairs = [(a, b) for a, b in pairs if a == a and b == b]
        if not pairs:
            continue
        third, last = (list(x) for x in zip(*pairs, strict=True))
        c = paired.compare(last, third)
        reading = ("one run" if c.ci_low != c.ci_low else "rising" if c.ci_low > 0
                   else "falling" if c.ci_high < 0 else "no trend detected")
        rows.append({"dataset": ds, "cell": cell_name(mla, eps), "n": c.n, "third quarter": c.mean_b,
                     "last quarter": c.mean_a, "change": c.mean_diff, "ci_low": c.ci_low,
                     "ci_high": c.ci_high, "p_t": c.p_t, "reading": reading,
                     "within_sd": sum(swing) / len(swing) if swing else math.nan,
                     "peak": float(curve.max()) if len(curve) else math.nan,
                     "peak_step": int(curve.idxmax()) if len(curve) else -1})
    return pd.DataFrame(rows)


def discounted(ret: float, length: int, discount: float) -> float:
    """An episode's discounted return from its start state at its mean reward per step (ret / length): the
    size of value its critic estimates (rewards are not recorded step by step)."""
    return ret / length * (1 - discount ** length) / (1 - discount) if length else math.nan


def episodes(df: pd.DataFrame) -> pd.DataFrame:
    """Per cell whose runs all have final_episodes.json (final_episodes.py): the final policy's episode
    lengths, how many reach the time limit, the critic's last Q estimate and the episodes' discounted
    return."""
    rows = []
    for (ds, mla, eps), g in df.groupby(["dataset", "mla", "epsilon"]):
        files = [Path(path) / "final_episodes.json" for path in g.path]
        if not all(f.is_file() for f in files):
            continue
        recs = [json.loads(f.read_text()) for f in files]
        lengths = [n for r in recs for n in r["episode_lengths"]]
        disc = [discounted(x, n, r["discount"]) for r in recs
                for x, n in zip(r["returns"], r["episode_lengths"], strict=True)]
        rows.append({"dataset": ds, "cell": cell_name(mla, eps), "runs": len(recs), "episodes": len(lengths),
                     "length": sum(lengths) / len(lengths), "shortest": min(lengths), "longest": max(lengths),
                     "at_limit": sum(n >= r["max_episode_steps"] for r in recs for n in r["episode_lengths"]),
                     "limit": recs[0]["max_episode_steps"], "q1": sum(r["q1_mean"] for r in recs) / len(recs),
                     "discounted": sum(disc) / len(disc), "discount": recs[0]["discount"],
                     "discount_tail": sum(r["discount"] ** n for r in recs for n in r["episode_lengths"])
                     / len(lengths)})
    return pd.DataFrame(rows)


def episodes_md(ep: pd.DataFrame) -> str:
    if ep.empty:
        return "(no final_episodes.json)\n"
    return _md(pd.DataFrame({
        "dataset": ep.dataset, "cell": ep.cell, "runs": ep.runs,
        "episode length: mean [shortest, longest]": [f"{m:.0f} [{a}, {b}]" for m, a, b in
                                                     zip(ep.length, ep.shortest, ep.longest, strict=True)],
        "episodes at the time limit": [f"{a} of {n}" for a, n in zip(ep.at_limit, ep.episodes, strict=True)],
        "critic's Q (last logged)": ep.q1.map(_f), "discounted return of the episodes": ep.discounted.map(_f),
        "discount^length": [f"{t:.3f}" for t in ep.discount_tail]}))


def convergence_summary(conv: pd.DataFrame) -> str:
    """One sentence: how many cells read rising, falling or no trend detected (naming the ones that moved)."""
    if conv.empty:
        return "no cell has runs with a third and a last quarter"
    parts = []
    for reading in ("rising", "falling", "no trend detected", "one run"):
        cells = conv[conv.reading == reading]
        if len(cells):
            named = "" if reading in ("no trend detected", "one run") else " (" + "; ".join(
                f"{r.dataset} {r.cell}" for r in cells.itertuples()) + ")"
            parts.append(f"{reading} in {len(cells)}{named}")
    return f"of {len(conv)} cells: " + ", ".join(parts)


def convergence_md(conv: pd.DataFrame) -> str:
    if conv.empty:
        return "(no run)\n"
    show = pd.DataFrame({
        "dataset": conv.dataset, "cell": conv.cell, "n": conv.n,
        "third quarter": conv["third quarter"].map(_f), "last quarter": conv["last quarter"].map(_f),
        "last - third [95% CI]": [f"{m:+.1f} [{lo:+.1f}, {hi:+.1f}]" if lo == lo else f"{m:+.1f}"
                                  for m, lo, hi in zip(conv.change, conv.ci_low, conv.ci_high, strict=True)],
        "p (t)": conv.p_t.map(_p), "reading": conv.reading,
        "eval-to-eval sd (last quarter)": conv.within_sd.map(_f)})
    return _md(show)


def times_md(t: pd.DataFrame) -> str:
    shown = t.assign(hours=[f"{h:.2f}" for h in t.hours])
    shown.columns = ["part (folder of runs/)", "runs", "attempts", "wall time (h)"]
    return (_md(shown) + f"\nIn all {t.hours.sum():.1f} hours, each part on one core ({t.runs.sum()} "
            "runs).\n")


def rules_md() -> str:
    return "".join(f"- *{k}*: {v}\n" for k, v in RULES.items())


def numbers(df: pd.DataFrame, cells: pd.DataFrame, comps: pd.DataFrame, cl: pd.DataFrame,
            conv: pd.DataFrame | None = None, ep: pd.DataFrame | None = None,
            missing: list[str] | None = None) -> dict[str, str]:
    """Every number a README may quote inline, by key: cell.<dataset>.<cell>.<metric> ('10.3 ± 0.8'),
    seeds.<dataset>.<cell>.<metric> (the per-seed values), behaviour.<dataset> ('56.0 / 86.9'),
    diff.<family>.<dataset>.<a> - <b>.<metric> ('+2.3 [+2.0, +2.7], p 0.001'), verdict.<claim>.<metric>,
    convergence.<dataset>.<cell> (the last quarter's mean minus the third's, with its 95% interval),
    swing.<dataset>.<cell> (the mean over runs of the sd of a run's evaluations in its last quarter),
    peak.<dataset>.<cell> (the highest point of the cell's mean curve, and its step),
    convergence.summary (the readings counted), order.<dataset>.<metric> (a Figure 6 row's max latent actions
    by mean score, highest first),
    paper.<Table 3 row>.<column> (the appendix's Table 3, for the rows run here),
    episodes.<dataset>.<cell>.<length|at-limit|range|q|discounted|tail> (episodes()), parts.missing."""
    out = {}
    for r in cells.itertuples():
        out[f"cell.{r.dataset}.{r.cell}.{r.metric}"] = _f(r.mean) + (f" ± {r.sd:.1f}" if r.sd == r.sd else "")
        out[f"seeds.{r.dataset}.{r.cell}.{r.metric}"] = r.values
    at_zero = cells.cell.str.startswith("mla ") & ~cells.cell.str.contains("eps")
    for (ds, metric), g in cells[at_zero].groupby(["dataset", "metric"]):
        if len(g) > 1:  # a Figure 6 row: its max latent actions (epsilon 0) by mean score, highest first
            out[f"order.{ds}.{metric}"] = " > ".join(
                f"{r.cell[4:]} ({r.mean:.1f})" for r in g.sort_values("mean", ascending=False).itertuples())
    ref = paper.load("table3")
    for ds, g in df.groupby("dataset"):
        out[f"behaviour.{ds}"] = " / ".join(f"{b:.1f}" for b in g.behaviour.iloc[0])
        row = g.paper_row.iloc[0]
        for col in ref.columns if row in ref.index else ():  # the appendix's Table 3 row of this dataset
            out[f"paper.{row}.{col}"] = _f(ref.at[row, col])
    for r in comps.itertuples():
        key = f"diff.{r.dataset}.{r.a} - {r.b}.{r.metric}"
        out[key] = (f"{r.mean_diff:+.1f} [{r.ci_low:+.1f}, {r.ci_high:+.1f}], t({r.df}) = {r.t:.2f}, "
                    f"p {_p(r.p_t)}" if r.t == r.t else f"{r.mean_diff:+.1f}")
        out[f"mde.{r.dataset}.{r.a} - {r.b}.{r.metric}"] = _f(r.mde)
    for r in cl.to_dict("records"):
        for metric in METRICS:
            out[f"verdict.{r['claim']}.{metric}"] = r[f"verdict {metric}"]
    for r in (conv if conv is not None else pd.DataFrame()).itertuples():
        out[f"convergence.{r.dataset}.{r.cell}"] = (f"{r.change:+.1f} [{r.ci_low:+.1f}, {r.ci_high:+.1f}]"
                                                    if r.ci_low == r.ci_low else f"{r.change:+.1f}")
        out[f"swing.{r.dataset}.{r.cell}"] = _f(r.within_sd)
        out[f"peak.{r.dataset}.{r.cell}"] = f"{r.peak:.1f} at step {r.peak_step:,}"
    if conv is not None:
        out["convergence.summary"] = convergence_summary(conv)
    for r in (ep if ep is not None else pd.DataFrame()).itertuples():
        key = f"episodes.{r.dataset}.{r.cell}"
        out[f"{key}.length"] = f"{r.length:.0f} steps"
        out[f"{key}.at-limit"] = f"{r.at_limit} of {r.episodes}"
        out[f"{key}.range"] = f"{r.shortest} to {r.longest} steps"
        out[f"{key}.q"] = _f(r.q1)
        out[f"{key}.discounted"] = _f(r.discounted)
        out[f"{key}.tail"] = f"{r.discount_tail:.3f}"
    if missing is not None:
        out["parts.missing"] = ", ".join(missing) if missing else "none"
    n = int(comps.n.max())
    out["seeds"] = str(n)
    out["commit"] = provenance(df)["commit"]
    out["detectable_sd"] = f"{paired.detectable_effect(n, ALPHA, POWER):.2f}"
    return out


def _flag(value) -> bool | None:
    return None if value is None or value != value else bool(value)


def provenance(df: pd.DataFrame) -> dict:
    """The one commit every run was trained at, from a clean tree, with one set of packages (ReportError
    naming a run otherwise): the README names it."""
    dirty = df[df.dirty != False]  # noqa: E712 (None: not recorded, counts as not clean)
    if len(dirty):
        raise ReportError(f"run '{dirty.path.iloc[0]}' was not trained from a clean tree (git_dirty "
                          f"{_flag(dirty.dirty.iloc[0])}): the study's runs come from a clean checkout")
    for key in ("commit", "packages"):
        if df[key].nunique(dropna=False) > 1:
            first = df[df[key] != df[key].iloc[0]].path.iloc[0]
            raise ReportError(f"the runs differ in their {key} ('{df.path.iloc[0]}' and '{first}'): give "
                              "the runs of one edition of the study")
    return {"commit": str(df.commit.iloc[0]), "packages": json.loads(df.packages.iloc[0])}


def fragments(runs_dir: Path, appendix: Path = EXCERPT, script: Path = HERE / "run_study.sh"
              ) -> tuple[dict[str, str], dict[str, pd.DataFrame]]:
    """The generated files' text, by name, and the frames behind them."""
    APPENDIX_TEXT[0] = read_appendix(appendix)
    check_quotes(APPENDIX_TEXT[0])
    df = load_cells(runs_dir)
    cells, comps = cell_table(df), comparisons(df)
    cl = claims(comps)
    n = int(comps.n.max())
    floor = 2 / 2 ** n
    effect = paired.detectable_effect(n, ALPHA, POWER)
    power_md = (f"With {n} seeds the two-sided paired t-test at alpha {ALPHA} finds a true mean difference "
                f"with power {POWER} only when it is at least {effect:.2f} "
                "times the sd of the per-seed differences: the column 'detectable' gives that difference in "
                "points for each comparison's observed sd, and a smaller true effect is more likely missed "
                f"than found. The exact sign-flip test's p cannot go below 2 / 2^{n} = {floor:.4f} with {n} "
                "pairs" + (" (below 0.05 needs 6 pairs), so it is reported beside the t-test as a "
                           "distribution-free check, not used for the verdicts" if floor >= ALPHA else
                           "; it is reported beside the t-test, not used for the verdicts") + ".\n")
    conv = convergence(df)
    parts, missing = parts_md(runs_dir, df, script)
    ep = episodes(df)
    nums = json.dumps(numbers(df, cells, comps, cl, conv, ep, missing), indent=1, sort_keys=True,
                      ensure_ascii=False)
    texts = {"rows.md": rows_md(df), "rows-last-k.md": rows_md(df, "last-k"),
             "figure6.md": sweep_md(df, "mla"), "figure7.md": sweep_md(df, "epsilon"),
             "cells.md": cells_md(cells), "comparisons.md": comparisons_md(comps), "claims.md": claims_md(cl),
             "rules.md": rules_md(), "power.md": power_md, "times.md": times_md(part_times(runs_dir, df)),
             "convergence.md": convergence_md(conv), "parts.md": parts, "episodes.md": episodes_md(ep),
             "numbers.json": nums + "\n"}
    return texts, {"cells.csv": cells, "comparisons.csv": comps, "claims.csv": cl, "convergence.csv": conv,
                   "episodes.csv": ep}


MARK = re.compile(r"<!-- report:(?P<key>[^>]+?) -->(?P<body>.*?)<!-- /report:(?P=key) -->", re.S)


def fill_readme(text: str, texts: dict[str, str]) -> str:
    """The README with every generated part replaced: a fragment (name without .md) as a block, a number of
    numbers.json inline."""
    nums = json.loads(texts["numbers.json"])

    def sub(m: re.Match) -> str:
        key = m.group("key")
        if f"{key}.md" in texts:
            return f"<!-- report:{key} -->\n{texts[key + '.md']}<!-- /report:{key} -->"
        if key in nums:
            return f"<!-- report:{key} -->{nums[key]}<!-- /report:{key} -->"
        raise ReportError(f"README: no generated part named '{key}'")

    return MARK.sub(sub, text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=Path, default=HERE / "runs", help="the study's runs folder")
    p.add_argument("--out", type=Path, default=HERE / "analysis" / "report", help="the generated files")
    p.add_argument("--readme", type=Path, default=None, help="a README whose generated parts to fill in")
    p.add_argument("--appendix", type=Path, default=EXCERPT,
                   help=f"the appendix's text, or the excerpt of its quoted lines (default {EXCERPT.name})")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 where a file differs")
    args = p.parse_args(argv)
    try:
        texts, frames = fragments(args.runs, args.appendix)
        # six significant digits: the files are compared byte for byte (--check), and the last digits of a
        # float may differ between machines while no number the README shows does
        files = {**texts, **{k: f.to_csv(index=False, float_format="%.6g") for k, f in frames.items()}}
        readme = fill_readme(args.readme.read_text(), texts) if args.readme else None
    except (ReportError, BadEvals, OSError) as e:
        print(f"report: error: {e}", file=sys.stderr)
        return 2
    if args.check:
        stale = [n for n, t in files.items()
                 if not (args.out / n).is_file() or (args.out / n).read_text() != t]
        if readme is not None and readme != args.readme.read_text():
            stale.append(str(args.readme))
        for n in stale:
            print(f"report: {n} differs from what the runs give", file=sys.stderr)
        return 1 if stale else 0
    args.out.mkdir(parents=True, exist_ok=True)
    for n, t in files.items():
        (args.out / n).write_text(t)
    if readme is not None:
        args.readme.write_text(readme)
    print(f"report: {len(files)} files in {args.out}" + (f"; filled in {args.readme}" if readme else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
