"""The batched (lockstep) Evaluator returns what one episode after another returns."""

import numpy as np
import pytest
import torch

from plas.envs.evaluator import EVAL_SEED_OFFSET, Evaluator, inference_threads, make_env


def test_batched_evaluation_equals_one_episode_after_another():
    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(11, 16), torch.nn.Tanh(), torch.nn.Linear(16, 3), torch.nn.Tanh()
    )
    ev = Evaluator("Hopper-v5", 3, seed=4, device=torch.device("cpu"), max_episode_steps=40)
    batched = ev(net)
    ev.close()
    env = make_env("Hopper-v5", 40)
    alone = []
    with torch.no_grad():
        for i in range(3):
            obs, _ = env.reset(seed=4 + EVAL_SEED_OFFSET + i)
            total, done = 0.0, False
            while not done:
                obs, r, term, trunc, _ = env.step(
                    net(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
                )
                total += r
                done = term or trunc
            alone.append(total)
    env.close()
    assert np.allclose(batched, alone, rtol=1e-4)
    assert len(set(np.round(alone, 3))) == 3  # distinct episodes, so the pairing is checked


def test_inference_threads_restores_the_setting():
    before = torch.get_num_threads()
    with inference_threads(torch.device("cpu"), 1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError), inference_threads(torch.device("cpu"), 1):
        raise RuntimeError
    assert torch.get_num_threads() == before
