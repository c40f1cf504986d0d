"""D4RL normalised scores: reference returns for every dataset of Tables 2-5, and clear errors."""

import pytest

from plas.data.scores import canonical_name, normalized_score, reference_scores

TABLE2_5 = (
    [f"{e}-{lv}" for e in ("hopper", "halfcheetah", "walker2d")
     for lv in ("random", "medium", "medium-replay", "medium-expert")] + ["hopper-medium-expert-b"]
    + ["maze2d-umaze", "maze2d-medium", "maze2d-large"]
    + [f"antmaze-{t}" for t in ("umaze", "umaze-diverse", "medium-play", "medium-diverse", "large-play",
                                "large-diverse")]
    + [f"{e}-{lv}" for e in ("pen", "hammer", "door", "relocate") for lv in ("human", "cloned", "expert")]
    + ["kitchen-complete", "kitchen-partial", "kitchen-mixed"]
)


@pytest.mark.parametrize("name", TABLE2_5)
def test_every_paper_dataset_has_references(name):
    lo, hi = reference_scores(name)
    assert hi > lo
    assert normalized_score(name, lo) == pytest.approx(0.0)
    assert normalized_score(name, hi) == pytest.approx(100.0)


def test_known_values_from_the_paper():
    # Table 2 -> Table 3, Latent column: hopper-medium-replay 888.4 -> 27.9; walker2d-medium 2047.0 -> 44.6
    assert round(normalized_score("hopper-medium-replay", 888.4), 1) == 27.9
    assert round(normalized_score("walker2d-medium", 2047.0), 1) == 44.6
    assert round(normalized_score("halfcheetah-medium-expert", 11716.9), 1) == 96.6
    assert round(normalized_score("maze2d-large", 334.6), 1) == 122.7  # v1 references
    assert normalized_score("antmaze-umaze", 0.7) == pytest.approx(70.0)
    assert normalized_score("kitchen-partial", 2.0) == pytest.approx(50.0)


def test_name_variants():
    assert canonical_name("hopper_medium_replay-v2") == "hopper-medium-replay"
    assert canonical_name("hopper-medium-expert(b)") == "hopper-medium-expert-b"
    assert canonical_name("hopper-medium-replay-local") == "hopper-medium-replay"
    assert reference_scores("maze2d-umaze-v0") == (0.94, 62.6)


def test_unknown_dataset_raises_clear_error():
    with pytest.raises(KeyError, match="no D4RL reference returns for dataset 'my-robot'"):
        normalized_score("my-robot", 1.0)
