"""PLAS: offline RL with a policy in the latent action space of a CVAE (Zhou et al., CoRL 2020)."""

__version__ = "0.1.0"
