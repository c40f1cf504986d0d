"""Evaluation: deterministic episodes in a Gymnasium env, all episodes stepped in lockstep with one batched
policy call per step (the policy's forward pass dominates at paper sizes, so batching is where time goes).

On the CPU the policy runs with one thread during evaluation: a forward pass of at most `episodes` rows gains
nothing from a second thread, and on a shared machine every multi-threaded kernel waits for its slowest
thread (measured: `python -m plas.bench --sections eval`, BENCHMARKS.md)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import gymnasium as gym
import numpy as np
import torch

from plas.envs.registry import make

EVAL_SEED_OFFSET = 10_000  # evaluation resets are seeded apart from training's seed


def make_env(env_id: str, max_episode_steps: int | None = None, render_mode: str | None = None) -> gym.Env:
    """The env to evaluate in (gymnasium-robotics ids and dict observations, flattened as the data's)."""
    return make(env_id, max_episode_steps, render_mode=render_mode)


def env_dims(env: gym.Env) -> tuple[int, int, float]:
    obs_space, act_space = env.observation_space, env.action_space
    if not isinstance(act_space, gym.spaces.Box) or not isinstance(obs_space, gym.spaces.Box):
        raise ValueError(f"env {env.spec.id if env.spec else env}: needs Box observation and action spaces")
    return int(np.prod(obs_space.shape)), int(np.prod(act_space.shape)), float(np.max(np.abs(act_space.high)))


@contextmanager
def inference_threads(device: torch.device, threads: int = 1) -> Iterator[None]:
    """torch's intra-op threads set to `threads` for the block on the CPU (restored after)."""
    if torch.device(device).type != "cpu":
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(min(threads, before))
    try:
        yield
    finally:
        torch.set_num_threads(before)


class Evaluator:
    """Runs `episodes` episodes per call; episode i of every call starts from reset(seed=base + i).
    `episode_env(i)`, if given, makes episode i's env instead of make_env (e.g. one that renders and records
    it); `lengths` holds the last call's episode lengths."""

    def __init__(self, env_id: str, episodes: int, seed: int, device: torch.device,
                 max_episode_steps: int | None = None, episode_env: Callable[[int], gym.Env] | None = None):
        self.envs = [episode_env(i) if episode_env else make_env(env_id, max_episode_steps)
                     for i in range(episodes)]
        self.seed_base = seed + EVAL_SEED_OFFSET
        self.device = device
        self.lengths = np.zeros(episodes, dtype=int)

    def __call__(self, policy: Callable[[torch.Tensor], torch.Tensor]) -> np.ndarray:
        with torch.inference_mode(), inference_threads(self.device):
            return self._run(policy)

    def _run(self, policy: Callable[[torch.Tensor], torch.Tensor]) -> np.ndarray:
        n = len(self.envs)
        obs = np.stack([env.reset(seed=self.seed_base + i)[0] for i, env in enumerate(self.envs)])
        obs = obs.reshape(n, -1).astype(np.float32)
        returns = np.zeros(n)
        self.lengths[:] = 0
        active = np.ones(n, dtype=bool)
        while active.any():
            idx = np.nonzero(active)[0]
            actions = policy(torch.as_tensor(obs[idx], device=self.device)).cpu().numpy()
            for j, i in enumerate(idx):
                o, r, terminated, truncated, _ = self.envs[i].step(actions[j])
                returns[i] += r
                self.lengths[i] += 1
                obs[i] = np.asarray(o, dtype=np.float32).reshape(-1)
                if terminated or truncated:
                    active[i] = False
        return returns

    def close(self) -> None:
        for env in self.envs:
            env.close()
