"""The CVAE cache key: what a trained CVAE depends on, and stable across versions so caches stay valid."""

from plas.config import compose
from plas.train.cvae_cache import cvae_key


def test_the_key_of_a_fast_cvae_is_the_one_made_before_the_impl_setting_existed():
    # The value the code before the redesign (c34cb38) computed for these inputs: cached CVAEs made then are
    # reused.
    assert cvae_key("abc", compose(["dataset=hopper-medium"]), 11, 3, 1.0) == "b2125a31846a3eb27d6e"


def test_the_key_follows_the_cvae_settings_the_seed_and_the_implementation():
    base = cvae_key("abc", compose(["dataset=hopper-medium"]), 11, 3, 1.0)
    for override in ("cvae.impl=reference", "cvae.lr=0.001", "seed=1", "cvae.precision=bf16"):
        assert cvae_key("abc", compose(["dataset=hopper-medium", override]), 11, 3, 1.0) != base, override
    # policy settings do not change which CVAE a run needs
    for override in ("policy.max_latent_action=0.5", "perturbation.epsilon=0.05", "policy.impl=reference"):
        assert cvae_key("abc", compose(["dataset=hopper-medium", override]), 11, 3, 1.0) == base, override
    assert cvae_key("abd", compose(["dataset=hopper-medium"]), 11, 3, 1.0) != base
