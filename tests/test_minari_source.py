"""Minari -> transitions: fixed episodes, a dataset made in the test with minari.DataCollector, reference
returns from metadata, a missing id (one line), and the Hydra spelling `dataset=minari
dataset.minari_id=...`."""

from __future__ import annotations

import json
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from conftest import REPO
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from plas.cli.train import main as train_main
from plas.data.minari import d4rl_name, episodes_to_transitions, make_random_dataset
from plas.data.sources import load_transitions, reference_returns
from plas.data.transitions import DatasetError

BOX = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)


def episode(obs, actions, rewards, terminations, truncations, eid=0):
    return SimpleNamespace(
        id=eid,
        observations=np.asarray(obs, dtype=np.float64),
        actions=np.asarray(actions),
        rewards=np.asarray(rewards),
        terminations=np.asarray(terminations),
        truncations=np.asarray(truncations),
    )


# episode A: 3 steps, ends in a real terminal; episode B: 2 steps, ends in a time-out.
EP_A = episode([[0, 0], [1, 1], [2, 2], [3, 3]], [[.1], [.2], [.3]], [1, 2, 3], [0, 0, 1], [0, 0, 0])
EP_B = episode([[10, 10], [11, 11], [12, 12]], [[.4], [.5]], [4, 5], [0, 0], [0, 1], eid=1)


def test_next_observations_keeps_every_step_and_the_timeout_bootstraps():
    t = episodes_to_transitions([EP_A, EP_B], BOX, "next_observations", "test")
    np.testing.assert_array_equal(t.observations, [[0, 0], [1, 1], [2, 2], [10, 10], [11, 11]])
    np.testing.assert_array_equal(t.next_observations, [[1, 1], [2, 2], [3, 3], [11, 11], [12, 12]])
    np.testing.assert_allclose(t.actions[:, 0], [.1, .2, .3, .4, .5], rtol=1e-6)
    np.testing.assert_array_equal(t.rewards, [1, 2, 3, 4, 5])
    np.testing.assert_array_equal(t.terminals, [0, 0, 1, 0, 0])  # the time-out is not a terminal
    assert t.observations.dtype == np.float32 and t.terminals.dtype == np.float32


def test_qlearning_drops_the_last_step_of_a_timed_out_episode_only():
    t = episodes_to_transitions([EP_A, EP_B], BOX, "qlearning", "test")
    np.testing.assert_array_equal(t.observations, [[0, 0], [1, 1], [2, 2], [10, 10]])
    np.testing.assert_array_equal(t.next_observations, [[1, 1], [2, 2], [3, 3], [11, 11]])
    np.testing.assert_array_equal(t.terminals, [0, 0, 1, 0])
    np.testing.assert_array_equal(t.rewards, [1, 2, 3, 4])


def test_dict_observations_are_flattened_in_the_space_key_order():
    space = gym.spaces.Dict(
        {"observation": gym.spaces.Box(-1, 1, (2,)), "desired_goal": gym.spaces.Box(-1, 1, (1,))}
    )
    assert list(space.spaces) == ["desired_goal", "observation"]  # Gymnasium sorts a plain dict's keys
    ep = SimpleNamespace(
        id=0,
        observations={"observation": np.array([[1, 2], [3, 4]]), "desired_goal": np.array([[9], [8]])},
        actions=np.zeros((1, 1)),
        rewards=np.zeros(1),
        terminations=np.array([True]),
        truncations=np.array([False]),
    )
    t = episodes_to_transitions([ep], space, "qlearning", "test")
    np.testing.assert_array_equal(t.observations, [[9, 1, 2]])
    np.testing.assert_array_equal(t.next_observations, [[8, 3, 4]])
    np.testing.assert_array_equal(
        t.observations[0], gym.spaces.flatten(space, {k: v[0] for k, v in ep.observations.items()})
    )


def test_an_episode_without_n_plus_1_observations_is_one_clear_line():
    bad = episode([[0, 0], [1, 1]], [[.1], [.2]], [1, 2], [0, 1], [0, 0], eid=7)
    with pytest.raises(DatasetError, match=r"episode 7 has 2 observations, 2 actions") as e:
        episodes_to_transitions([bad], BOX, "qlearning", "Minari dataset 'x'")
    assert "\n" not in str(e.value)


def test_d4rl_names_of_minari_ids():
    assert d4rl_name("mujoco/hopper/medium-v0") == "hopper-medium"
    assert d4rl_name("D4RL/pointmaze/umaze-v2") == "maze2d-umaze"
    assert d4rl_name("D4RL/antmaze/medium-play-v1") == "antmaze-medium-play"
    assert d4rl_name("D4RL/door/human-v2") == "door-human"
    assert d4rl_name("my/own") is None


def compose_minari(overrides):
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        return compose("config", overrides=["dataset=minari", "experiment=debug"] + overrides)


def test_a_datacollector_dataset_loads_to_the_right_transitions(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    # Hopper falls over under random actions: episodes end in real terminals and in 15-step time-outs.
    made = make_random_dataset("test/hopper/random-v0", "Hopper-v5", episodes=6, max_episode_steps=15, seed=3,
                               ref_min_score=-20.0, ref_max_score=3000.0)
    episodes = list(made.iterate_episodes())
    assert {bool(e.terminations[-1]) for e in episodes} == {True, False}  # both kinds of ending are tested

    cfg = compose_minari(["dataset.minari_id=test/hopper/random-v0"])
    for mode, expect_len in (("next_observations", sum(len(e.actions) for e in episodes)),
                             ("qlearning", sum(len(e.actions) - (not e.terminations[-1]) for e in episodes))):
        cfg.dataset.transitions = mode
        data, files = load_transitions(cfg.dataset)
        assert len(data) == expect_len and files == [str(tmp_path / "minari" / "test/hopper/random-v0")]
        i = 0
        for e in episodes:
            n = len(e.actions) if (mode == "next_observations" or e.terminations[-1]) else len(e.actions) - 1
            np.testing.assert_array_equal(data.observations[i:i + n], e.observations[:n].astype(np.float32))
            np.testing.assert_array_equal(
                data.next_observations[i : i + n], e.observations[1 : n + 1].astype(np.float32)
            )
            np.testing.assert_array_equal(data.actions[i:i + n], e.actions[:n])
            np.testing.assert_array_equal(data.rewards[i:i + n], e.rewards[:n].astype(np.float32))
            np.testing.assert_array_equal(data.terminals[i:i + n], e.terminations[:n].astype(np.float32))
            i += n
        assert i == len(data)
    assert reference_returns(cfg.dataset) == (-20.0, 3000.0)  # the dataset's metadata


def test_references_without_metadata_come_from_d4rl_by_the_id(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    make_random_dataset("mujoco/hopper/medium-v0", "Hopper-v5", episodes=1, max_episode_steps=5)
    cfg = compose_minari(["dataset.minari_id=mujoco/hopper/medium-v0"])
    assert reference_returns(cfg.dataset) == (-20.272305, 3234.3)
    cfg.dataset.ref_min_score, cfg.dataset.ref_max_score = 1.0, 2.0  # explicit settings win
    assert reference_returns(cfg.dataset) == (1.0, 2.0)


def test_sources_can_mix_minari_datasets_and_keep_episode_boundaries(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    a = make_random_dataset("test/a-v0", "Hopper-v5", episodes=2, max_episode_steps=10, seed=0)
    b = make_random_dataset("test/b-v0", "Hopper-v5", episodes=2, max_episode_steps=10, seed=5)
    cfg = compose_minari(
        ["dataset.minari_id=null", "dataset.env_id=Hopper-v5", "dataset.transitions=next_observations"]
    )
    cfg.dataset.sources = OmegaConf.create([{"name": "a", "minari_id": "test/a-v0", "path": None},
                                            {"name": "b", "minari_id": "test/b-v0", "path": None}])
    data, files = load_transitions(cfg.dataset)
    assert len(files) == 2 and len(data) == a.total_steps + b.total_steps
    first_b = next(iter(b.iterate_episodes()))
    np.testing.assert_array_equal(
        data.observations[a.total_steps], first_b.observations[0].astype(np.float32)
    )


def outputs(plas_env: dict) -> dict:
    return {k: plas_env[k] for k in ("PLAS_CVAE_CACHE", "PLAS_DATA_DIR")}


def test_a_missing_minari_id_fails_with_one_clear_line(tmp_path, plas_env, command):
    run_dir = tmp_path / "run"
    done = command(
        train_main,
        "dataset=minari",
        "dataset.minari_id=D4RL/nothing/here-v0",
        f"hydra.run.dir={run_dir}",
        env={"MINARI_DATASETS_PATH": tmp_path / "minari", **outputs(plas_env)},
    )
    assert done.code == 2
    lines = [x for x in done.err.splitlines() if x.strip()]
    assert len(lines) == 1, done.err
    assert "Minari dataset 'D4RL/nothing/here-v0' not found at" in lines[0] and "never downloads" in lines[0]
    assert not run_dir.exists()


def test_plas_trains_on_a_local_minari_dataset_by_its_id(tmp_path, plas_env, monkeypatch, command):
    """The command line spelling: `plas dataset=minari dataset.minari_id=...` (plas's main() in-process),
    evaluated in the dataset's own env."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    made = make_random_dataset("mujoco/hopper/medium-v0", "Hopper-v5", episodes=3, max_episode_steps=20)
    expected = sum(len(e.actions) - (not e.terminations[-1]) for e in made.iterate_episodes())  # qlearning
    run_dir = tmp_path / "run"
    done = command(
        train_main,
        "dataset=minari",
        "dataset.minari_id=mujoco/hopper/medium-v0",
        "experiment=debug",
        "cvae.steps=4",
        "policy.steps=4",
        "eval.every=4",
        "eval.episodes=1",
        "eval.last_k=1",
        "checkpoint.every=4",
        "log.every=2",
        f"hydra.run.dir={run_dir}",
        env=outputs(plas_env),
    )
    assert done.code == 0, done.err[-2000:]
    assert (
        "reference returns (-20.272305, 3234.3) from the D4RL reference returns of hopper-medium" in done.out
    )
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["transitions"] == expected and s["dataset_files"] == [
        str(tmp_path / "minari/mujoco/hopper/medium-v0")
    ]
    assert s["status"] == "completed" and s["env_id"] == "minari:mujoco/hopper/medium-v0"
    assert s["final_normalized_score"] == pytest.approx(
        100 * (s["final_return"] + 20.272305) / (3234.3 + 20.272305)
    )
