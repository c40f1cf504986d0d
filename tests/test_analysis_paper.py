"""The shipped paper tables: Table 3 follows from Table 2 and Table 5 from Table 4 by D4RL's formula (with
plas.data.scores' reference returns) except in the cells where the paper itself is inconsistent."""

from __future__ import annotations

import shutil

import pytest

from analysis import paper
from plas.data.scores import normalized_score

# The paper's own inconsistencies (found by check_consistency, verified by hand):
KNOWN = {
    # Table 2 prints halfcheetah-medium-expert's BRAC-v return (4926.6) for walker2d too; 81.6 implies ~3747.
    ("table3", "walker2d-medium-expert", "BRAC-v"),
    # 104.0 implies 2.23, not 3.1.
    ("table3", "walker2d-random", "Latent"),
    # antmaze returns are success rates printed with one decimal; these three differ by more than that.
    ("table5", "antmaze-umaze", "BCQ"),
    ("table5", "antmaze-umaze-diverse", "BCQ"),
    ("table5", "antmaze-large-play", "BCQ"),
}


def test_shape_and_transcription():
    t2, t3, t4, t5 = (paper.load(t) for t in ("table2", "table3", "table4", "table5"))
    assert t2.shape == t3.shape == (13, 5) and t4.shape == t5.shape == (24, 6)
    assert list(t2.index) == list(t3.index) and list(t4.index) == list(t5.index)
    # spot checks against the appendix text
    assert t2.at["hopper-medium-expert(b)", "Latent"] == 3592.4
    assert t2.at["hopper-medium-replay", "BRAC-v"] == -0.8  # printed with a U+2212 minus
    assert t3.at["halfcheetah-random", "BCQ"] == 2.2
    assert t4.at["hammer-expert", "BC"] == 16140.8 and t5.at["kitchen-partial", "Latent"] == 43.9
    assert paper.baselines("table4") == ["BC", "SAC-off", "BEAR", "BRAC-v", "BCQ"]


def test_table3_and_5_follow_from_2_and_4_except_known_cells():
    found = {(m.table, m.dataset, m.column) for m in paper.check_consistency()}
    assert found == KNOWN
    # and every other cell really is reproduced (to the printed rounding)
    for ret_t, score_t in paper.RETURN_TABLES.items():
        r, s = paper.load(ret_t), paper.load(score_t)
        for ds in r.index:
            for col in r.columns:
                if (score_t, ds, col) in KNOWN:
                    continue
                tol = 6.0 if ds.startswith("antmaze") else (1.3 if ds.startswith("kitchen") else 0.1)
                assert normalized_score(ds, r.at[ds, col]) == pytest.approx(s.at[ds, col], abs=tol), (ds, col)


def test_check_detects_a_wrong_cell(tmp_path, monkeypatch):
    for f in paper.DATA_DIR.glob("paper_table*.csv"):
        shutil.copy(f, tmp_path / f.name)
    path = tmp_path / "paper_table3.csv"
    path.write_text(path.read_text().replace("hopper-medium,52.1,", "hopper-medium,53.1,"))
    monkeypatch.setattr(paper, "DATA_DIR", tmp_path)
    found = {(m.table, m.dataset, m.column) for m in paper.check_consistency()}
    assert found == KNOWN | {("table3", "hopper-medium", "BEAR")}
