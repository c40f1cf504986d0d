"""`mmd`: the appendix's MMD simulations (Figures 8 and 9) with BEAR's sampled MMD estimator."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import seaborn as sns

from analysis.common import PAGE_WIDTH, plt, save_figure

KERNELS = ("gaussian", "laplacian")
DEFAULT_SIGMAS = (0.1, 1.0, 5.0, 10.0, 20.0)


def kernel(diff: np.ndarray, name: str, sigma: float) -> np.ndarray:
    """BEAR's kernels, with sigma as BEAR writes it (not squared): exp(-d^2 / (2 sigma)),
    exp(-|d| / (2 sigma))."""
    if name == "gaussian":
        return np.exp(-np.square(diff) / (2.0 * sigma))
    if name == "laplacian":
        return np.exp(-np.abs(diff) / (2.0 * sigma))
    raise ValueError(f"unknown kernel '{name}' (known: {', '.join(KERNELS)})")


def _pair_mean(a: np.ndarray, b: np.ndarray, name: str, sigma: float) -> np.ndarray:
    """Mean of k(a_i, b_j) over all pairs i, j (diagonal included, as BEAR does), per leading index."""
    return kernel(a[..., :, None] - b[..., None, :], name, sigma).mean(axis=(-2, -1))


def mmd_squared(x: np.ndarray, y: np.ndarray, name: str, sigma: float) -> np.ndarray:
    """BEAR's sampled MMD^2 between sample sets x (..., n) and y (..., m): the V-statistic
    mean k(x, x') + mean k(y, y') - 2 mean k(x, y), diagonal pairs included."""
    return _pair_mean(x, x, name, sigma) + _pair_mean(y, y, name, sigma) - 2.0 * _pair_mean(x, y, name, sigma)


def bear_mmd(x: np.ndarray, y: np.ndarray, name: str, sigma: float) -> np.ndarray:
    """The loss BEAR constrains: sqrt(MMD^2 + 1e-6) (the 1e-6 keeps the square root differentiable)."""
    return np.sqrt(mmd_squared(x, y, name, sigma) + 1e-6)


def gaussian_kernel_expectation(mean_diff: float, var_sum: float, sigma: float) -> float:
    """E exp(-(X - Y)^2 / (2 sigma)) for X - Y ~ N(mean_diff, var_sum): the closed form used to test the
    estimator."""
    return math.sqrt(sigma / (sigma + var_sum)) * math.exp(-mean_diff ** 2 / (2.0 * (sigma + var_sum)))


def expected_v_statistic_gaussians(m1: float, s1: float, m2: float, s2: float, sigma: float, n: int) -> float:
    """E of mmd_squared (Gaussian kernel) for n samples each of N(m1, s1^2) and N(m2, s2^2): the population
    MMD^2 plus the V-statistic's diagonal bias (each k(x_i, x_i) = 1 enters with weight 1/n)."""
    kxx = gaussian_kernel_expectation(0.0, 2 * s1 ** 2, sigma)
    kyy = gaussian_kernel_expectation(0.0, 2 * s2 ** 2, sigma)
    kxy = gaussian_kernel_expectation(m1 - m2, s1 ** 2 + s2 ** 2, sigma)
    return (1 / n + (1 - 1 / n) * kxx) + (1 / n + (1 - 1 / n) * kyy) - 2 * kxy


@dataclass
class Settings:
    samples: int = 10          # samples per distribution in one estimate (BEAR matches 5-10 per state)
    repeats: int = 500         # estimates averaged per point (rounded up to even: antithetic pairs)
    sigmas: tuple[float, ...] = DEFAULT_SIGMAS
    spread: str = "std"        # how N(m, x) is read: "std" (numpy's and torch's scale) or "var"
    fig8_x: tuple[float, float, int] = (0.0, 3.0, 121)
    fig9_x: tuple[float, float, int] = (-3.0, 3.0, 241)
    seed: int = 0


def _scale(value: np.ndarray | float, spread: str) -> np.ndarray | float:
    if spread not in ("std", "var"):
        raise ValueError(f"setting '--spread' must be std or var, not '{spread}'")
    return np.sqrt(value) if spread == "var" else value


def _curve_block(diff_xx: np.ndarray, diff_xy: np.ndarray, kyy: np.ndarray, name: str,
                 sigma: float) -> np.ndarray:
    """BEAR's loss for a block of x values: diff arrays (X or 1, R, n, m) -> (X, R)."""
    kxx = kernel(diff_xx, name, sigma).mean(axis=(-2, -1))
    kxy = kernel(diff_xy, name, sigma).mean(axis=(-2, -1))
    return np.sqrt(np.maximum(kxx + kyy - 2.0 * kxy, 0.0) + 1e-6)


def simulate(s: Settings) -> pd.DataFrame:
    """Both figures' curves, long form: figure, kernel, sigma, x, mmd (mean over repeats), sem.
    Every x reuses the same standard-normal and uniform draws (common random numbers): the curves then
    move only with x, not with fresh noise, and come out smooth with a moderate number of repeats."""
    if s.samples < 1 or s.repeats < 3:
        raise ValueError("settings '--samples' must be >= 1 and '--repeats' >= 3")
    rng = np.random.default_rng(s.seed)
    h, n = (s.repeats + 1) // 2, s.samples
    r = 2 * h
    # Antithetic pairs: the second half of the repeats are the first half's draws negated. Both set-ups are
    # symmetric under x -> -x, so the averaged curves come out exactly symmetric (the minimum does not wander
    # off x = 0 with the sample mean of the draws) at no cost in bias.
    anti = lambda a: np.concatenate([a, -a]).astype(np.float32)  # noqa: E731
    z = anti(rng.standard_normal((h, n)))      # agent draws, shifted and scaled per x
    beh8 = anti(rng.standard_normal((h, n)))   # Figure 8 behaviour: N(0, 1)
    u = rng.uniform(1.0, 2.0, (h, n))          # Figure 9 behaviour: uniform on [-2, -1] U [1, 2]
    beh9 = anti(np.where(rng.random((h, n)) < 0.5, -u, u))
    pair = lambda a, b: a[..., :, None] - b[..., None, :]  # noqa: E731
    block = max(1, int(4e7 // (r * n * n)))  # x values per block: caps each diff array near 160 MB
    rows = []
    for fig, xs, beh in (("figure8", np.linspace(*s.fig8_x[:2], s.fig8_x[2]), beh8),
                         ("figure9", np.linspace(*s.fig9_x[:2], s.fig9_x[2]), beh9)):
        dyy = pair(beh, beh)
        kyys = {(k, sg): kernel(dyy, k, sg).mean(axis=(-2, -1)) for k in KERNELS for sg in s.sigmas}
        for start in range(0, len(xs), block):
            xb = xs[start:start + block].astype(np.float32)[:, None, None]
            if fig == "figure8":   # agent N(0, x): x * z
                a = _scale(xb, s.spread) * z
                dxx = pair(a, a)
            else:                  # agent N(x, 0.5): x + 0.5 z; its own pair differences do not depend on x
                a = xb + np.float32(_scale(0.5, s.spread)) * z
                dxx = pair(z, z)[None] * np.float32(_scale(0.5, s.spread))
            dxy = pair(a, beh)
            for name in KERNELS:
                for sigma in s.sigmas:
                    loss = _curve_block(dxx, dxy, kyys[(name, sigma)], name, sigma).astype(np.float64)
                    pairs = 0.5 * (loss[:, :h] + loss[:, h:])  # independent units are the pairs
                    mean, sem = pairs.mean(axis=1), pairs.std(axis=1, ddof=1) / math.sqrt(h)
                    rows += [(fig, name, sigma, float(x), float(m), float(e))
                             for x, m, e in zip(xb[:, 0, 0], mean, sem, strict=True)]
    df = pd.DataFrame(rows, columns=["figure", "kernel", "sigma", "x", "mmd", "sem"])
    df["x"] = df["x"].round(6)
    return df.sort_values(["figure", "kernel", "sigma", "x"]).reset_index(drop=True)


def plot(df: pd.DataFrame, figure: str, s: Settings) -> plt.Figure:
    """Rows: kernels; columns: sigmas; each panel its own y-range (the sigmas differ in scale by orders of
    magnitude); the minimum of each curve is marked."""
    d = df[df.figure == figure]
    sigmas = sorted(d.sigma.unique())
    fig, axes = plt.subplots(len(KERNELS), len(sigmas), figsize=(PAGE_WIDTH * min(len(sigmas), 5) / 5, 3.8),
                             squeeze=False, sharex=True)
    palette = sns.color_palette("deep", len(KERNELS))
    for i, name in enumerate(KERNELS):
        for j, sigma in enumerate(sigmas):
            ax = axes[i][j]
            c = d[(d.kernel == name) & (d.sigma == sigma)]
            sns.lineplot(data=c, x="x", y="mmd", ax=ax, color=palette[i], linewidth=1.4)
            ax.fill_between(c.x, c.mmd - 2 * c["sem"], c.mmd + 2 * c["sem"], color=palette[i], alpha=0.25,
                            lw=0)
            best = c.loc[c.mmd.idxmin()]
            ax.plot(best.x, best.mmd, "v", color="black", ms=5)
            for ref in ((1.0,) if figure == "figure8" else (-1.5, 1.5)):
                ax.axvline(ref, color="grey", ls=":", lw=0.8)
            twin = figure == "figure9" and abs(best.x) > 1e-9  # the curve is symmetric: minima at +-x
            if twin:
                ax.plot(-best.x, best.mmd, "v", color="black", ms=5)
            where = f"\u00b1{abs(best.x):.2f}" if twin else f"{best.x:.2f}"
            ax.set_title(f"{name}, $\\sigma$ = {sigma:g}\nmin at x = {where}", fontsize=7)
            ax.set_xlabel("x" if i == len(KERNELS) - 1 else "")
            ax.set_ylabel("MMD loss" if j == 0 else "")
            ax.tick_params(labelsize=6)
    fig.tight_layout()
    return fig


def caption(figure: str, s: Settings) -> str:
    what = "standard deviation" if s.spread == "std" else "variance"
    setup = (f"behaviour N(0, 1), agent N(0, x) (x a {what})" if figure == "figure8" else
             f"behaviour uniform on [-2, -1] U [1, 2], agent N(x, 0.5) (0.5 a {what})")
    return (f"BEAR's sampled MMD loss against x: {setup}; {s.samples} samples per distribution, mean of "
            f"{s.repeats} estimates per point, band: ± 2 standard errors; rows: kernels, columns: kernel "
            "sigma; triangle: the minimum; dotted: "
            + ("x = 1." if figure == "figure8"
               else "the centres of the behaviour's two intervals, x = ±1.5."))


def run(out: Path, s: Settings, dpi: int) -> str:
    df = simulate(s)
    out.mkdir(parents=True, exist_ok=True)
    df[["figure", "kernel", "sigma", "x", "mmd"]].to_csv(out / "mmd.csv", index=False)
    df.to_csv(out / "mmd_with_sem.csv", index=False)
    lines = [f"mmd: {s.samples} samples per distribution, {s.repeats} repeats per point, sigmas "
             f"{', '.join(f'{v:g}' for v in s.sigmas)}, N(m, v) read with v as a {s.spread}"]
    for figure in ("figure8", "figure9"):
        paths = save_figure(plot(df, figure, s), out, figure, dpi, caption(figure, s))
        lines.append(f"  wrote {', '.join(str(p) for p in paths)}")
    mins = df.loc[df.groupby(["figure", "kernel", "sigma"]).mmd.idxmin(), ["figure", "kernel", "sigma", "x"]]
    for _, m in mins[mins.figure == "figure9"].iterrows():
        where = f"+-{abs(m.x):.2f}" if abs(m.x) > 1e-9 else "0.00"
        lines.append(f"  figure9 {m.kernel} sigma={m.sigma:g}: minimum at x={where}")
    lines.append(f"  wrote {out / 'mmd.csv'}")
    return "\n".join(lines)
