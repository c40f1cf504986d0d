"""Writing D4RL-layout HDF5 files (atomically) and the simplest recipe, D4RL's `random` level."""

from __future__ import annotations

import json
import os
from importlib.metadata import version
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np

from plas.utils import atomic_write_bytes


def write_d4rl_hdf5(path: Path, arrays: dict[str, np.ndarray], metadata: dict | None = None) -> Path:
    """Write D4RL's keys (nested ones as 'infos/qpos') and `metadata/*`; the file appears whole or not at
    all."""
    path = Path(path)

    def write(f):
        with h5py.File(f, "w") as h5:
            for key, value in arrays.items():
                h5.create_dataset(key, data=value, compression=None)
            for key, value in (metadata or {}).items():
                if isinstance(value, (dict, list, tuple)):
                    value = json.dumps(value)
                h5.create_dataset(f"metadata/{key}", data=value if value is not None else "null")
            h5.attrs["complete"] = True

    atomic_write_bytes(path, write)
    return path


def rollout_random(env_id: str, transitions: int, seed: int,
                   max_episode_steps: int = 1000) -> dict[str, np.ndarray]:
    """Uniform random actions, episodes of at most max_episode_steps; a step at the limit is a time-out."""
    env = gym.make(env_id, max_episode_steps=max_episode_steps)
    env.action_space.seed(seed)
    cols: dict[str, list] = {k: [] for k in ("observations", "actions", "rewards", "terminals", "timeouts",
                                             "next_observations", "infos/qpos", "infos/qvel")}
    obs, _ = env.reset(seed=seed)
    t = 0
    for _ in range(transitions):
        data = env.unwrapped.data
        qpos, qvel = data.qpos.copy(), data.qvel.copy()
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        t += 1
        timeout = bool(truncated) and not terminated
        for key, value in (("observations", obs), ("actions", action), ("rewards", reward),
                           ("terminals", terminated), ("timeouts", timeout), ("next_observations", next_obs),
                           ("infos/qpos", qpos), ("infos/qvel", qvel)):
            cols[key].append(value)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
            t = 0
    # Data that stops mid-episode: that episode was cut by a limit, not ended, so it is a time-out.
    if t > 0:
        cols["timeouts"][-1] = True
    env.close()
    out = {k: np.asarray(v) for k, v in cols.items()}
    for k in ("observations", "actions", "rewards", "next_observations"):
        out[k] = out[k].astype(np.float32)
    out["terminals"] = out["terminals"].astype(bool)
    out["timeouts"] = out["timeouts"].astype(bool)
    return out


def make_random_dataset(path: Path, env_id: str, transitions: int, seed: int,
                        max_episode_steps: int = 1000) -> Path:
    arrays = rollout_random(env_id, transitions, seed, max_episode_steps)
    episode_returns = _episode_returns(arrays)
    meta = {"env_id": env_id, "level": "random", "agent": "uniform-random", "seed": seed,
            "behaviour_return_mean": float(np.mean(episode_returns)) if episode_returns else None,
            "gymnasium_version": gym.__version__, "mujoco_version": version("mujoco"),
            "made_by": f"plas (pid {os.getpid()})"}
    return write_d4rl_hdf5(path, arrays, meta)


def _episode_returns(arrays: dict[str, np.ndarray]) -> list[float]:
    ends = arrays["terminals"] | arrays["timeouts"]
    returns, acc = [], 0.0
    for r, end in zip(arrays["rewards"], ends, strict=True):
        acc += float(r)
        if end:
            returns.append(acc)
            acc = 0.0
    return returns
