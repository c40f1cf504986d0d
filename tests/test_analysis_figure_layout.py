"""The figures of the reproduction study's first-edition runs (tests/fixtures/study-1st; issue 25): each
dataset panel on its own y range, sd bands within the seeds' range, the data's behaviour on every panel (one
line per source file), BC and behaviour told apart, a one-panel figure on a canvas of its size, the scale of
the runs stated."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import PolyCollection

from analysis import __main__ as cli
from analysis import figures

RUNS = Path(__file__).resolve().parent / "fixtures" / "study-1st"  # the study's first edition (its README)
TABLES = RUNS / "tables"  # hopper-medium and hopper-medium-expert (b) (two source files), 3 seeds each


@pytest.fixture
def drawn(monkeypatch):
    """The matplotlib figures the commands save, kept open for the test to read."""
    figs = []
    original = figures.save_figure

    def keep(fig, out, name, dpi, caption=""):
        fig.canvas.draw()  # the Agg canvas's renderer: for where the texts and panels are drawn
        figs.append((fig, [ax for ax in fig.axes if ax.get_visible()], caption, fig.canvas.get_renderer()))
        return original(fig, out, name, dpi, caption)

    monkeypatch.setattr(figures, "save_figure", keep)
    return figs


def test_curves_panels_own_y_range_clipped_bands_and_behaviour_lines(drawn, tmp_path):
    assert cli.main(["curves", str(TABLES), "--out", str(tmp_path), "--dpi", "40"]) == 0
    fig, axes, caption, r = drawn[0]
    assert len(axes) == 2
    assert axes[0].get_ylim() != axes[1].get_ylim()  # no shared y
    assert not axes[0].get_shared_y_axes().joined(axes[0], axes[1])
    # each band stays within the lowest and highest seed (curves.csv: every run's value at every step)
    per = pd.read_csv(tmp_path / "curves.csv")
    lo, hi = per.normalized_score.min(), per.normalized_score.max()
    for ax in axes:
        for band in (c for c in ax.collections if isinstance(c, PolyCollection)):
            ys = np.concatenate([p.vertices[:, 1] for p in band.get_paths()])
            assert ys.min() >= lo - 1e-9 and ys.max() <= hi + 1e-9
    # the medium-expert (b) panel: its two source files' behaviour (56.0 and 86.9), brown dotted; BC black
    # dashed: different colours and styles
    mexp = next(ax for ax in axes if "expert" in ax.get_title())
    brown = [line for line in mexp.get_lines() if line.get_color() == figures.BEHAVIOUR_COLOUR]
    assert sorted(round(line.get_ydata()[0], 1) for line in brown) == [56.0, 86.9]
    bc = [line for line in mexp.get_lines() if line.get_color() == figures.BC_COLOUR]
    assert bc and {line.get_linestyle() for line in bc}.isdisjoint({line.get_linestyle() for line in brown})
    # titles of neighbouring panels do not overlap
    boxes = [ax.title.get_window_extent(r) for ax in axes]
    assert boxes[0].x1 < boxes[1].x0
    for text in ("10,000 policy steps", "15,000 CVAE steps", "10 episodes per evaluation every 1,000 steps",
                 "3 seeds", "own y range", "clipped"):
        assert text in caption, text
    assert fig._suptitle is not None and "10,000 policy steps" in fig._suptitle.get_text()


@pytest.mark.parametrize("command,name", [("sensitivity", "figure6"), ("ablation", "figure7")])
def test_one_panel_figure_fills_its_canvas_and_says_its_axis(drawn, tmp_path, command, name):
    paths = [str(RUNS / "figure6")] + ([str(RUNS / "figure7"), "--mla", "0.5"] if name == "figure7" else [])
    assert cli.main([command, *paths, "--out", str(tmp_path), "--dpi", "40"]) == 0
    fig, axes, caption, r = drawn[0]
    (ax,) = axes
    # the panel spans most of the saved canvas (the canvas is the figure's tight bounding box)
    whole = fig.get_tightbbox(r)
    panel = ax.get_window_extent(r).transformed(fig.dpi_scale_trans.inverted())
    assert panel.width / whole.width > 0.6
    assert "categorical" in ax.get_xlabel() and "categorical" in caption
    assert "3 seeds" in caption and "10,000 policy steps" in caption
    assert [line for line in ax.get_lines() if line.get_color() == figures.BEHAVIOUR_COLOUR]
    assert [line for line in ax.get_lines() if line.get_color() == figures.BC_COLOUR]
