"""The one flattening of dict observations, used for the data and the env alike (so a policy trained on a
Minari dataset sees exactly the vector the env gives it)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


# ---- one flattening for data and env -----------------------------------------------------------------
def obs_layout(space: gym.Space, prefix: str = "") -> list[tuple[str, tuple[int, ...]]]:
    """(key path, shape) of every leaf, in the order they are flattened: a Dict space's own key order
    (Gymnasium sorts the keys of a Dict built from a plain dict, e.g. achieved_goal, desired_goal,
    observation)."""
    if isinstance(space, gym.spaces.Dict):
        return [leaf for key, sub in space.spaces.items() for leaf in obs_layout(sub, f"{prefix}{key}/")]
    if isinstance(space, gym.spaces.Box):
        return [(prefix.rstrip("/") or "obs", tuple(space.shape))]
    raise ValueError(f"observation space {space} is not a Box or a Dict of Boxes")


def flatten_batch(space: gym.Space, obs) -> np.ndarray:
    """(n, dim) float32 from n observations: an array (n, *shape) for a Box, a dict of such for a Dict
    space."""
    if isinstance(space, gym.spaces.Dict):
        missing = [k for k in space.spaces if k not in obs]
        if missing:
            raise ValueError(f"observation lacks key(s) {missing} of its space")
        return np.concatenate([flatten_batch(sub, obs[key]) for key, sub in space.spaces.items()], axis=1)
    arr = np.asarray(obs, dtype=np.float32)
    return arr.reshape(len(arr), -1)


def flat_dim(space: gym.Space) -> int:
    return int(sum(np.prod(shape, dtype=int) for _, shape in obs_layout(space)))


class FlattenDict(gym.ObservationWrapper):
    """A Dict observation as the one vector `flatten_batch` makes of the same dict in the data."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._source = env.observation_space
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (flat_dim(self._source),), np.float32)

    def observation(self, observation):
        return flatten_batch(self._source, _add_batch_axis(observation))[0]


def _add_batch_axis(obs):
    if isinstance(obs, dict):
        return {k: _add_batch_axis(v) for k, v in obs.items()}
    return np.asarray(obs)[None]
