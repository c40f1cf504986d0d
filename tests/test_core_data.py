"""Loader tests on tiny files in D4RL's exact layout: each variant, and each bad-input case."""

import h5py
import numpy as np
import pytest
import torch
from conftest import dataset_config, write_d4rl_file

from plas.data.batch import TensorBuffer
from plas.data.d4rl import d4rl_file_name, locate, qlearning_transitions, read_hdf5, to_transitions
from plas.data.sources import load_transitions
from plas.data.transitions import DatasetError


def reference_qlearning(data, max_episode_steps=1000):
    """D4RL's qlearning_dataset, written out as its loop (the documented semantics)."""
    n = data["rewards"].shape[0]
    use_timeouts = "timeouts" in data
    obs_, next_, act_, rew_, done_ = [], [], [], [], []
    episode_step = 0
    for i in range(n - 1):
        done_bool = bool(data["terminals"][i])
        final = data["timeouts"][i] if use_timeouts else episode_step == max_episode_steps - 1
        if (not use_timeouts) and final:
            episode_step = 0
            continue
        if final:
            episode_step = 0
            continue
        if done_bool or final:
            episode_step = 0
        obs_.append(data["observations"][i])
        next_.append(data["observations"][i + 1])
        act_.append(data["actions"][i])
        rew_.append(data["rewards"][i])
        done_.append(done_bool)
        episode_step += 1
    return (np.array(obs_), np.array(act_), np.array(next_), np.array(rew_), np.array(done_))


@pytest.mark.parametrize("timeouts", [True, False])
@pytest.mark.parametrize("terminal_every", [None, 17])
def test_qlearning_matches_d4rl_loop(tmp_path, timeouts, terminal_every):
    path = write_d4rl_file(tmp_path / "f.hdf5", n=400, episode_len=50, timeouts=timeouts,
                           terminal_every=terminal_every)
    data = read_hdf5(path)
    t = qlearning_transitions(data, max_episode_steps=50)
    obs, act, nxt, rew, done = reference_qlearning(data, max_episode_steps=50)
    assert len(t) == len(obs)
    np.testing.assert_array_equal(t.observations, obs)
    np.testing.assert_array_equal(t.actions, act)
    np.testing.assert_array_equal(t.next_observations, nxt)
    np.testing.assert_array_equal(t.rewards, rew)
    np.testing.assert_array_equal(t.terminals, done.astype(np.float32))
    if terminal_every is None:
        assert len(t) == 400 - 400 // 50  # one final step per 50-step episode is dropped


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_qlearning_without_timeouts_counts_steps_like_d4rl(seed):
    rng = np.random.default_rng(seed)
    n = 300
    data = {"observations": rng.normal(size=(n, 3)).astype(np.float32),
            "actions": rng.normal(size=(n, 2)).astype(np.float32),
            "rewards": rng.normal(size=n).astype(np.float32), "terminals": rng.random(n) < 0.05}
    t = qlearning_transitions(data, max_episode_steps=10)
    obs, act, nxt, rew, done = reference_qlearning(data, max_episode_steps=10)
    assert len(t) == len(obs) < n - 1
    np.testing.assert_array_equal(t.observations, obs)
    np.testing.assert_array_equal(t.terminals, done.astype(np.float32))


def test_next_observations_mode_keeps_every_transition_and_bootstraps_timeouts(tmp_path):
    path = write_d4rl_file(tmp_path / "f.hdf5", n=200, episode_len=50, terminal_every=30)
    data = read_hdf5(path)
    t = to_transitions(data, "next_observations", 1000, str(path))
    assert len(t) == 200
    np.testing.assert_array_equal(t.next_observations, data["next_observations"])
    # time-outs are not terminals: only the true terminals have done = 1
    np.testing.assert_array_equal(t.terminals, data["terminals"].astype(np.float32))
    assert t.terminals.sum() == data["terminals"].sum() > 0


def test_column_shaped_rewards_and_float64_are_accepted(tmp_path):
    path = write_d4rl_file(tmp_path / "f.hdf5", n=120, column_shape=True, dtype=np.float64)
    data = read_hdf5(path)
    assert data["rewards"].shape == (120,) and data["terminals"].shape == (120,)
    t = qlearning_transitions(data, 1000)
    assert t.observations.dtype == np.float32 and t.rewards.dtype == np.float32


def test_next_observations_mode_without_key_is_refused(tmp_path):
    path = write_d4rl_file(tmp_path / "f.hdf5", next_obs=False)
    with pytest.raises(DatasetError, match="next_observations"):
        to_transitions(read_hdf5(path), "next_observations", 1000, str(path))


def _rewrite(path, key, value):
    with h5py.File(path, "a") as f:
        del f[key]
        if value is not None:
            f[key] = value


@pytest.mark.parametrize("key,value,message", [
    ("actions", None, "missing key 'actions'"),
    ("rewards", np.zeros((300, 2)), "key 'rewards' must have shape"),
    ("terminals", np.zeros(299, dtype=bool), "key 'terminals' has 299 rows"),
    ("observations", np.zeros(300), "key 'observations' must be 2-D"),
    ("next_observations", np.zeros((300, 4), dtype=np.float32), "key 'next_observations' has width 4"),
])
def test_bad_files_name_the_key(d4rl_file, key, value, message):
    _rewrite(d4rl_file, key, value)
    with pytest.raises(DatasetError, match=message) as e:
        read_hdf5(d4rl_file)
    assert str(d4rl_file) in str(e.value) and "\n" not in str(e.value)


def test_nan_values_are_refused(d4rl_file):
    with h5py.File(d4rl_file, "a") as f:
        obs = f["observations"][()]
        obs[5, 2] = np.nan
        obs[9, 0] = np.inf
        f["observations"][...] = obs
    with pytest.raises(DatasetError, match=r"'observations' has NaN or inf values in 2 rows"):
        read_hdf5(d4rl_file)


def test_not_hdf5_and_incomplete_files_are_refused(tmp_path):
    bad = tmp_path / "bad.hdf5"
    bad.write_text("not an hdf5 file")
    with pytest.raises(DatasetError, match="not a readable HDF5 file"):
        read_hdf5(bad)
    inc = write_d4rl_file(tmp_path / "inc.hdf5")
    with h5py.File(inc, "a") as f:
        f.attrs["complete"] = False
    with pytest.raises(DatasetError, match="incomplete"):
        read_hdf5(inc)


def test_locate_uses_d4rl_cache_and_subfolder(tmp_path, monkeypatch):
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path))
    assert d4rl_file_name("hopper-medium-replay") == "hopper_medium_replay-v2.hdf5"
    with pytest.raises(DatasetError) as e:
        locate(None, None, "hopper-medium-replay")
    assert "hopper_medium_replay-v2.hdf5" in str(e.value) and "gym_mujoco_v2" in str(e.value)
    target = write_d4rl_file(tmp_path / "gym_mujoco_v2" / "hopper_medium_replay-v2.hdf5")
    assert locate(None, None, "hopper-medium-replay") == target
    top = write_d4rl_file(tmp_path / "hopper_medium_replay-v2.hdf5")
    assert locate(None, None, "hopper-medium-replay") == top
    with pytest.raises(DatasetError, match="file not found"):
        locate(str(tmp_path / "nope.hdf5"), None, "x")


def _ds(**kw):
    base = dict(name="hopper-medium", env_id="Hopper-v5", max_episode_steps=1000, obs_dim=11, action_dim=3)
    base.update(kw)
    return dataset_config(**base)


def test_sources_are_concatenated_per_source(tmp_path):
    a = write_d4rl_file(tmp_path / "a.hdf5", n=100, episode_len=50, seed=1)
    b = write_d4rl_file(tmp_path / "b.hdf5", n=150, episode_len=50, seed=2)
    ds = _ds(
        name="hopper-medium-expert-b", sources=[{"name": "m", "path": str(a)}, {"name": "e", "path": str(b)}]
    )
    t, files = load_transitions(ds)
    ta = qlearning_transitions(read_hdf5(a), 1000)
    tb = qlearning_transitions(read_hdf5(b), 1000)
    assert files == [str(a), str(b)] and len(t) == len(ta) + len(tb)
    # no transition spans the two files: the first file's transitions are exactly its own
    np.testing.assert_array_equal(t.next_observations[: len(ta)], ta.next_observations)
    np.testing.assert_array_equal(t.observations[len(ta):], tb.observations)


def test_dimension_mismatch_with_config_is_refused(d4rl_file):
    with pytest.raises(DatasetError, match="obs size 11, but dataset.obs_dim is 17"):
        load_transitions(_ds(path=str(d4rl_file), obs_dim=17))


def test_tensor_buffer_sample_is_an_index_draw():
    n = 50
    obs = torch.arange(n * 2, dtype=torch.float32).reshape(n, 2)
    buf = TensorBuffer.from_arrays(obs, obs[:, :1] * 10, obs[:, 0] * 100, obs + 0.5,
                                   (torch.arange(n) % 2).float(), device="cpu", seed=0)
    b = buf.sample(32)
    i = (b.state[:, 0] / 2).long()
    assert torch.equal(b.action[:, 0], obs[i, 0] * 10)
    assert torch.equal(b.reward[:, 0], obs[i, 0] * 100)
    assert torch.equal(b.next_state, obs[i] + 0.5)
    assert torch.equal(b.not_done[:, 0], 1.0 - (i % 2).float())
    assert b.reward.shape == (32, 1) and b.not_done.shape == (32, 1)
