"""The eval section: 10 full-length Hopper-v5 episodes with a paper-size policy, the batched `Evaluator`
against one episode after another."""

from __future__ import annotations

import statistics
import time

import gymnasium as gym
import numpy as np
import torch

from plas.bench.trainers import policy_trainer
from plas.envs.evaluator import EVAL_SEED_OFFSET, Evaluator, inference_threads

EPISODES, LENGTH, ENV_ID = 10, 1000, "Hopper-v5"


def _make_env() -> gym.Env:
    # termination off, so every episode runs the full LENGTH steps
    return gym.make(ENV_ID, terminate_when_unhealthy=False, max_episode_steps=LENGTH)


def bench_eval(args, device) -> dict:
    """10 episodes x 1000 steps of Hopper-v5 (termination off, so every episode runs the full 1000 steps)
    with a paper-size policy: the batched Evaluator vs one episode after another (batch-1 policy calls)."""
    policy = policy_trainer(device).policy

    def one_after_another() -> float:
        env = _make_env()
        start = time.perf_counter()
        # the same thread setting as the Evaluator's, so the ratio is batching alone
        with torch.inference_mode(), inference_threads(device):
            for i in range(EPISODES):
                obs, _ = env.reset(seed=EVAL_SEED_OFFSET + i)
                done = False
                while not done:
                    a = policy(torch.as_tensor(obs, dtype=torch.float32,
                                               device=device)[None]).cpu().numpy()[0]
                    obs, _, term, trunc, _ = env.step(a)
                    done = term or trunc
        env.close()
        return time.perf_counter() - start

    evaluator = Evaluator(ENV_ID, EPISODES, 0, device, LENGTH)
    evaluator.close()
    evaluator.envs = [_make_env() for _ in range(EPISODES)]

    def batched() -> float:
        start = time.perf_counter()
        returns = evaluator(policy)
        assert len(returns) == EPISODES and np.isfinite(returns).all()
        return time.perf_counter() - start

    times = {"one after another": [], "batched (plas Evaluator)": []}
    for _ in range(max(1, min(args.repeats, 3))):
        times["one after another"].append(one_after_another())
        times["batched (plas Evaluator)"].append(batched())
    evaluator.close()
    return {name: (statistics.median(t), t) for name, t in times.items()}


def print_eval(e: dict) -> float:
    """Prints the section; returns the speed-up of the batched evaluator."""
    ratio = e["one after another"][0] / e["batched (plas Evaluator)"][0]
    print(f"\n== evaluation: {EPISODES} episodes x {LENGTH} steps, {ENV_ID}, seconds (median)")
    for name, (sec, _) in e.items():
        print(f"{name:<28}{sec:>8.2f}")
    print(f"speed-up batched: {ratio:.2f}")
    return ratio
