"""Transitions (s, a, r, s', terminal) as numpy arrays, the one error type for bad data, and the checks that
need the run's settings (the action box, the scale of the returns)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class DatasetError(ValueError):
    """A dataset problem found before training; the message is one line naming the file and the key."""


# float32 holds up to 3.4e38, so values whose squares (MSE losses, Adam's second moments) must stay finite are
# bounded near 1.8e19; this limit on observations leaves a margin of 100 for the batch sums and the layers'
# gains.
MAGNITUDE_LIMIT = 1e18
# The critic's Adam second moments hold (TD error x activation)^2: the TD errors reach the returns' scale, and
# the activations keep growing through a run. Measured with (64, 64) networks at discount 0.99: rewards of
# 1e17 overflowed the critic's exp_avg_sq after 800 steps, 1e15 after 6,900; 1e12 ran 30,000 steps with it at
# 7e34, 1e10 at 7e30. Returns up to 1e12 (rewards up to 1e10 at discount 0.99) leave room for a run of the
# paper's length; beyond that training cannot stay finite in float32.
RETURN_LIMIT = 1e12


@dataclass
class Transitions:
    observations: np.ndarray  # (N, obs_dim) float32
    actions: np.ndarray  # (N, act_dim) float32
    rewards: np.ndarray  # (N,) float32
    next_observations: np.ndarray  # (N, obs_dim) float32
    terminals: np.ndarray  # (N,) float32, 1.0 where the episode really ended (not a time-out)

    def __len__(self) -> int:
        return len(self.observations)

    @property
    def obs_dim(self) -> int:
        return self.observations.shape[1]

    @property
    def action_dim(self) -> int:
        return self.actions.shape[1]

    @staticmethod
    def concatenate(parts: list[Transitions]) -> Transitions:
        return Transitions(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                             ("observations", "actions", "rewards", "next_observations", "terminals")))


def check_action_box(t: Transitions, max_action: float, clip: bool, where: str) -> Transitions:
    """Actions must lie in [-max_action, max_action] (the decoder's tanh cannot reach beyond); outside it the
    data is refused, or clipped into it where `clip` (dataset.clip_actions), saying how many rows were."""
    outside = (np.abs(t.actions) > max_action).any(axis=1)
    n = int(outside.sum())
    if n == 0:
        return t
    if not clip:
        raise DatasetError(f"{where}: key 'actions' has {n} of {len(t)} transitions outside the action box "
                           f"[-{max_action:g}, {max_action:g}] (dataset.max_action; largest |a| "
                           f"{float(np.abs(t.actions).max()):.4g}): set dataset.clip_actions=true to clip "
                           "them into it, or dataset.max_action to the data's bound")
    print(f"[plas] {where}: clipped the actions of {n} of {len(t)} transitions into [-{max_action:g}, "
          f"{max_action:g}] (dataset.clip_actions=true)", flush=True)
    t.actions = np.clip(t.actions, -max_action, max_action)
    return t


def check_reward_scale(rewards: np.ndarray, discount: float, where: str) -> None:
    """The returns' scale, |r| up to 1 / (1 - discount) times over (or over the whole data without
    discounting), must stay within RETURN_LIMIT, or the critic's squared gradients overflow float32 and
    training cannot stay finite."""
    if len(rewards) == 0:
        return
    big = float(np.abs(rewards).max())
    horizon = 1.0 / (1.0 - discount) if discount < 1 else float(len(rewards))
    if big * horizon > RETURN_LIMIT:
        raise DatasetError(f"{where}: key 'rewards' has |r| up to {big:.3g}; with policy.discount "
                           f"{discount:g} the returns reach {big * horizon:.3g}, beyond {RETURN_LIMIT:.0e}, "
                           "where the critic's squared gradients overflow float32 and training cannot stay "
                           "finite (rescale the rewards)")
