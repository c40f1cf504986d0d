"""PLAS: offline RL with a policy in the latent action space of a CVAE (Zhou et al., CoRL 2020).

`plas.load_policy(path)` loads a trained policy (plas/policy.py). It is imported on first use (PEP 562's
module `__getattr__`), not here: every `plas.*` import runs this file first, and the settings, the analysis
and the Hydra plugins must not pay for torch, Gymnasium and MuJoCo when they do not need them.
"""

__version__ = "0.1.0"
__all__ = ["Policy", "PolicyFileError", "__version__", "load_policy"]
_LAZY = {"Policy", "PolicyFileError", "load_policy"}


def __getattr__(name: str):
    if name in _LAZY:
        import plas.policy  # the one deferred import of the package (see the docstring)

        return getattr(plas.policy, name)
    raise AttributeError(f"module 'plas' has no attribute {name!r}")
