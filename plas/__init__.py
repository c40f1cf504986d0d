"""PLAS: offline RL with a policy in the latent action space of a CVAE (Zhou et al., CoRL 2020)."""

from plas.policy import Policy, PolicyFileError, load_policy

__version__ = "0.1.0"
__all__ = ["Policy", "PolicyFileError", "__version__", "load_policy"]
