"""Recording env steps in D4RL's columns, resumable chunk storage, and policy / random rollouts."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from plas.utils import atomic_write_bytes, atomic_write_json

COLUMNS = ("observations", "actions", "rewards", "terminals", "timeouts", "next_observations",
           "infos/qpos", "infos/qvel")
_FLOAT32 = ("observations", "actions", "rewards", "next_observations")
_FLOAT64 = ("infos/qpos", "infos/qvel")  # the simulator's own precision, so a state can be set back exactly


def make_env(env_id: str, max_episode_steps: int) -> gym.Env:
    """The env with Gymnasium's TimeLimit at max_episode_steps (D4RL's 1000 for locomotion)."""
    return gym.make(env_id, max_episode_steps=max_episode_steps)


class Recorder(gym.Wrapper):
    """Wraps a time-limited env and keeps every step in D4RL's columns. A step at the time limit is a
    time-out, not a terminal (unless the env also terminated on that step); qpos/qvel are the state the
    step started from, as in D4RL's files."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.rows: dict[str, list] = {k: [] for k in COLUMNS}
        self.episode_returns: list[float] = []  # of finished episodes (terminal or time limit)
        self._obs = None
        self._return = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs, self._return = obs, 0.0
        return obs, info

    def step(self, action):
        data = self.env.unwrapped.data
        qpos, qvel = data.qpos.copy(), data.qvel.copy()
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        for key, value in (("observations", self._obs), ("actions", np.asarray(action)), ("rewards", reward),
                           ("terminals", bool(terminated)), ("timeouts", bool(truncated) and not terminated),
                           ("next_observations", next_obs), ("infos/qpos", qpos), ("infos/qvel", qvel)):
            self.rows[key].append(value)
        self._obs = next_obs
        self._return += float(reward)
        if terminated or truncated:
            self.episode_returns.append(self._return)
        return next_obs, reward, terminated, truncated, info

    def __len__(self) -> int:
        return len(self.rows["observations"])

    def take(self) -> dict[str, np.ndarray]:
        """The rows recorded since the last take, as arrays (and forget them)."""
        out = to_arrays(self.rows)
        self.rows = {k: [] for k in COLUMNS}
        return out


def to_arrays(rows: dict[str, list]) -> dict[str, np.ndarray]:
    out = {}
    for key in COLUMNS:
        arr = np.asarray(rows[key])
        out[key] = arr.astype(np.float32 if key in _FLOAT32 else np.float64 if key in _FLOAT64 else bool)
    return out


def concat(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in parts]) for k in COLUMNS}


def cut(arrays: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """The first n rows; if row n-1 ends no episode, the data stops mid-episode: that episode was cut by a
    limit, so its last step is a time-out (D4RL's convention), never a terminal."""
    out = {k: v[:n].copy() for k, v in arrays.items()}
    if n and not (out["terminals"][-1] or out["timeouts"][-1]):
        out["timeouts"][-1] = True
    return out


def episode_returns(arrays: dict[str, np.ndarray]) -> list[float]:
    """Returns of the episodes in the arrays (the last one counts even if cut)."""
    ends = arrays["terminals"] | arrays["timeouts"]
    idx = np.nonzero(ends)[0]
    sums = np.add.reduceat(arrays["rewards"].astype(np.float64), np.r_[0, idx[:-1] + 1]) if len(idx) else []
    return [float(s) for s in sums]


class ChunkStore:
    """Rows appended as chunk files chunk-<first row>.npz (each written atomically). The owner's state file
    says how many rows count: chunks past that point were written after the last checkpoint and are
    dropped."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def _chunks(self) -> list[tuple[int, Path]]:
        if not self.folder.is_dir():
            return []
        found = [(int(m.group(1)), p) for p in self.folder.iterdir()
                 if (m := re.fullmatch(r"chunk-(\d+)\.npz", p.name))]
        return sorted(found)

    def append(self, first_row: int, arrays: dict[str, np.ndarray]) -> None:
        if len(arrays["observations"]) == 0:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        named = {k.replace("/", "__"): v for k, v in arrays.items()}
        atomic_write_bytes(self.folder / f"chunk-{first_row:010d}.npz", lambda f: np.savez(f, **named))

    def load(self, rows: int) -> dict[str, np.ndarray] | None:
        """The first `rows` rows (None when rows == 0); stale chunks are deleted."""
        parts, have = [], 0
        for first, path in self._chunks():
            if first >= rows or first != have:
                path.unlink()
                continue
            with np.load(path) as z:
                parts.append({k: z[k.replace("/", "__")] for k in COLUMNS})
            have += len(parts[-1]["observations"])
        if have < rows:
            raise RuntimeError(f"{self.folder}: the checkpoint counts {rows} rows but its chunks hold "
                               f"{have}; delete the folder to start this collection again")
        return {k: v[:rows] for k, v in concat(parts).items()} if parts else None


def rollout(env_id: str, transitions: int, seed: int, max_episode_steps: int, work: Path,
            act: Callable[[np.ndarray], np.ndarray] | None = None, checkpoint_every: int = 50_000,
            desc: str = "rollout") -> tuple[dict[str, np.ndarray], list[float]]:
    """`transitions` steps of `act` (None: uniform random actions), episodes of at most max_episode_steps.
    Episode e resets with seed + e and, for a policy, reseeds torch with seed + e, so a rollout resumed
    from its last checkpoint (episode boundaries, in `work`) gives the same data as one never stopped.
    Returns the arrays (the last episode cut with a time-out) and the returns of the finished episodes."""
    work = Path(work)
    state_path = work / "rollout.json"
    store = ChunkStore(work / "chunks")
    state = json.loads(state_path.read_text()) if state_path.is_file() else {"rows": 0, "episode": 0,
                                                                            "returns": []}
    parts = [p] if (p := store.load(state["rows"])) is not None else []
    rows, episode, returns = state["rows"], state["episode"], list(state["returns"])
    env = Recorder(make_env(env_id, max_episode_steps))
    bar = tqdm(total=transitions, initial=min(rows, transitions), desc=desc, unit="step", mininterval=2.0,
               dynamic_ncols=True)
    try:
        while rows + len(env) < transitions:
            obs, _ = env.reset(seed=seed + episode)
            env.action_space.seed(seed + episode)
            torch.manual_seed(seed + episode)
            done = False
            while not done and rows + len(env) < transitions:
                action = env.action_space.sample() if act is None else act(obs)
                obs, _, terminated, truncated, _ = env.step(action)
                done = terminated or truncated
                bar.update(1)
            episode += 1
            if done:
                returns.append(env.episode_returns[-1])
            if len(env) >= checkpoint_every and done:  # checkpoint at an episode boundary
                store.append(rows, arrays := env.take())
                parts.append(arrays)
                rows += len(arrays["observations"])
                atomic_write_json({"rows": rows, "episode": episode, "returns": returns}, state_path)
    finally:
        bar.close()
        env.close()
    if len(env):
        parts.append(env.take())
    return cut(concat(parts), transitions), returns
