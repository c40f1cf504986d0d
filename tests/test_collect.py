"""plas-collect: tiny SAC collections (a few hundred steps, tiny networks) checked key by key, time-outs vs
terminals, interruption + resume, medium-expert, the quickstart's generate path, and bad settings."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest
from omegaconf import OmegaConf

pytest.importorskip("stable_baselines3")

from conftest import dataset_config, write_d4rl_file  # noqa: E402

from plas.config import GenerateConfig, compose  # noqa: E402
from plas.data.collect import recipe  # noqa: E402
from plas.data.collect.recipe import CollectError, collect, load_config  # noqa: E402
from plas.data.d4rl import read_hdf5
from plas.data.sources import behaviour_line, load_transitions  # noqa: E402
from plas.data.transitions import DatasetError  # noqa: E402

LIMIT = 40  # episode limit of the tiny collections: short enough that episodes time out
KEYS = {"observations": (np.float32, 11), "actions": (np.float32, 3), "rewards": (np.float32, None),
        "terminals": (np.bool_, None), "timeouts": (np.bool_, None), "next_observations": (np.float32, 11),
        "infos/qpos": (np.float64, 6), "infos/qvel": (np.float64, 6)}
META = (
    "env_id",
    "env_version",
    "level",
    "size",
    "agent",
    "agent_training_steps",
    "behaviour_eval_return_mean",
    "behaviour_return_mean",
    "behaviour_normalized_score",
    "seed",
    "versions",
    "policy_file",
    "max_episode_steps",
    "episodes",
    "ref_min_score",
    "ref_max_score",
)


def tiny(tmp, **extra):
    """Settings for a SAC run of a few hundred steps with (16, 16) networks."""
    settings = {
        "env": "hopper", "level": "medium-replay", "size": "small", "seed": 0, "progress": False,
        "data_dir": str(tmp / "data"), "work_dir": str(tmp / "work"), "max_episode_steps": LIMIT,
        "agent": {"net_arch": [16, 16], "learning_starts": 50, "batch_size": 32, "buffer_size": 5000},
        "eval": {"every": 100, "episodes": 1}, "checkpoint": {"every": 60},
        "medium": {"target_return": 1.0e9, "max_steps": 300, "at_budget": "use"},
        "expert": {"target_return": 1.0e9, "max_steps": 400},
        "sizes": {"small": {"random": 150, "medium": 150, "expert": 150}},
    }
    return load_config(OmegaConf.merge(settings, extra))


def arrays(path):
    with h5py.File(path, "r") as f:
        data = {k: np.asarray(f[k][()]) for k in KEYS}
        meta = {k: f[f"metadata/{k}"][()] for k in f["metadata"]}
        complete = bool(f.attrs["complete"])
    meta = {k: v.decode() if isinstance(v, bytes) else v for k, v in meta.items()}
    return data, meta, complete


@pytest.fixture(scope="module")
def replay_file(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("collect")
    return collect(tiny(tmp)), tmp


def test_medium_replay_file_has_every_key_dtype_and_metadata(replay_file):
    path, _ = replay_file
    data, meta, complete = arrays(path)
    assert complete and path.name == "hopper-medium-replay.hdf5"
    for key, (dtype, width) in KEYS.items():
        assert data[key].dtype == dtype, key
        assert data[key].shape == ((300, width) if width else (300,)), key
    assert set(META) <= set(meta), set(META) - set(meta)
    assert meta["env_id"] == "Hopper-v5" and meta["env_version"] == "v5" and meta["level"] == "medium-replay"
    assert meta["agent"] == "stable-baselines3 SAC" and meta["agent_training_steps"] == 300
    assert meta["seed"] == 0 and meta["max_episode_steps"] == LIMIT
    versions = json.loads(meta["versions"])
    assert versions["stable-baselines3"] and versions["gymnasium"] and versions["torch"]
    # the behaviour return is the mean over the data's finished episodes, recomputed here
    ends = np.nonzero(data["terminals"] | data["timeouts"])[0]
    starts = np.r_[0, ends[:-1] + 1]
    finished = [data["rewards"][s:e + 1].sum() for s, e in zip(starts, ends, strict=True)
                if data["terminals"][e] or e - s + 1 == LIMIT]
    assert meta["episodes"] == len(finished) > 0
    assert meta["behaviour_return_mean"] == pytest.approx(np.mean(finished), rel=1e-5)
    assert meta["behaviour_normalized_score"] == pytest.approx(
        100 * (np.mean(finished) + 20.272305) / (3234.3 + 20.272305), rel=1e-5)
    # the behaviour policy is saved with the data and loads again
    from stable_baselines3 import SAC

    model = SAC.load(meta["policy_file"], device="cpu")
    assert model.predict(data["observations"][0], deterministic=True)[0].shape == (3,)


def test_the_loader_accepts_the_file(replay_file):
    path, tmp = replay_file
    read_hdf5(path)
    # `plas dataset=hopper-medium-replay source=local` reads the file plas-collect wrote in data_dir
    ds = compose(["dataset=hopper-medium-replay", "source=local", f"data_dir={tmp / 'data'}",
                  f"dataset.max_episode_steps={LIMIT}"]).dataset
    data, files = load_transitions(ds)
    assert files == [str(path)] and ds.name == "hopper-medium-replay-local"
    raw, _, _ = arrays(path)
    # qlearning_dataset drops each time-out step (and the very last row), keeps terminals
    assert len(data) == int((~raw["timeouts"][:-1]).sum())
    assert data.terminals.sum() == raw["terminals"][:-1].sum()
    line = behaviour_line(ds, files)
    assert line is not None and "normalised" in line


def test_time_outs_and_terminals_are_where_they_belong(replay_file):
    path, _ = replay_file
    d, _, _ = arrays(path)
    n = len(d["rewards"])
    t = 0
    for i in range(n):
        t += 1
        assert not (d["terminals"][i] and d["timeouts"][i]), i
        if d["timeouts"][i]:  # at the limit; only the last row may be a cut before it
            assert t == LIMIT or i == n - 1, (i, t)
        if t == LIMIT:
            assert d["terminals"][i] or d["timeouts"][i], i
        if d["terminals"][i]:  # Hopper ends when unhealthy: height <= 0.7 or |angle| >= 0.2 (or big state)
            z, angle = d["next_observations"][i, 0], d["next_observations"][i, 1]
            assert z <= 0.7 or abs(angle) >= 0.2 or np.abs(d["next_observations"][i, 1:]).max() >= 100, i
        if d["terminals"][i] or d["timeouts"][i]:
            t = 0
        elif i + 1 < n:
            np.testing.assert_array_equal(d["next_observations"][i], d["observations"][i + 1])
    assert d["terminals"].any() and d["timeouts"][:-1].any()  # both kinds occur in this data
    # qpos/qvel are the state each step starts from: Hopper's observation is qpos[1:] and clipped qvel
    np.testing.assert_allclose(d["observations"][:, :5], d["infos/qpos"][:, 1:], atol=1e-6)
    np.testing.assert_allclose(d["observations"][:, 5:], np.clip(d["infos/qvel"], -10, 10), atol=1e-5)


def test_interrupted_collection_resumes_and_completes(tmp_path, monkeypatch, capsys):
    cfg = tiny(tmp_path, level="medium", medium={"max_steps": 500})
    out = tmp_path / "data" / "hopper-medium-small.hdf5"
    from plas.data.collect import sac

    real_evaluate, calls = sac.evaluate, []

    def interrupted(*args, **kwargs):  # Ctrl-C during the third evaluation (step 300)
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real_evaluate(*args, **kwargs)

    monkeypatch.setattr(sac, "evaluate", interrupted)
    with pytest.raises(KeyboardInterrupt):
        collect(cfg)
    assert not out.exists()  # nothing the loader could take for a dataset
    state = json.loads(next((tmp_path / "work").glob("Hopper-v5-sac-*/state.json")).read_text())
    assert 60 <= state["steps"] < 300 and state["medium"] is None
    monkeypatch.setattr(sac, "evaluate", real_evaluate)

    real_act, acts = recipe._policy_act, []

    def act_then_stop(path, plan):  # and once more in the middle of the rollout
        policy = real_act(path, plan)

        def act(obs):
            acts.append(1)
            if len(acts) == 120:
                raise KeyboardInterrupt
            return policy(obs)
        return act

    monkeypatch.setattr(recipe, "_policy_act", act_then_stop)
    with pytest.raises(KeyboardInterrupt):
        collect(cfg)
    assert f"resuming the SAC run in {tmp_path / 'work'}" in capsys.readouterr().out
    assert not out.exists()
    monkeypatch.setattr(recipe, "_policy_act", real_act)
    collect(cfg)
    data, meta, complete = arrays(out)
    assert complete and len(data["observations"]) == 150 and meta["agent_training_steps"] == 500
    read_hdf5(out)
    # the resumed rollout equals one made in a single go from the same policy
    rerun = tiny(tmp_path, level="medium", medium={"max_steps": 500}, out=str(tmp_path / "again.hdf5"))
    collect(rerun)
    np.testing.assert_array_equal(arrays(tmp_path / "again.hdf5")[0]["actions"], data["actions"])


def test_medium_expert_is_medium_then_expert_with_boundaries_kept(tmp_path):
    path = collect(tiny(tmp_path, level="medium-expert"))
    data, meta, _ = arrays(path)
    medium, _, _ = arrays(tmp_path / "data" / "hopper-medium-small.hdf5")
    expert, emeta, _ = arrays(tmp_path / "data" / "hopper-expert-small.hdf5")
    assert emeta["agent_training_steps"] == 400 and meta["level"] == "medium-expert"
    k = len(data["observations"]) - len(expert["observations"])
    assert 0 < k <= len(medium["observations"])
    np.testing.assert_array_equal(data["observations"][:k], medium["observations"][:k])
    np.testing.assert_array_equal(data["observations"][k:], expert["observations"])
    assert data["terminals"][k - 1] or data["timeouts"][k - 1]  # medium ends with a whole episode
    sources = json.loads(meta["sources"])
    assert [s["level"] for s in sources] == ["medium", "expert"]


def generating_dataset(tmp_path):
    """The quickstart's dataset section with a `generate.collect` block at toy sizes, for a missing file."""
    cfg = compose(["dataset=quickstart", f"data_dir={tmp_path}"]).dataset
    cfg.generate = GenerateConfig(level="medium-replay", seed=0, collect={
        "env": "hopper", "agent": {"net_arch": [16, 16], "learning_starts": 50, "batch_size": 32},
        "eval": {"every": 100, "episodes": 1}, "checkpoint": {"every": 100},
        "medium": {"max_steps": 200, "at_budget": "use"}, "progress": False})
    cfg.path = str(tmp_path / "qs.hdf5")
    return cfg


def test_generate_collects_the_quickstart_style_dataset_once(tmp_path, capsys):
    """A dataset config with a `generate.collect` block (the quickstart's recipe before its file was shipped,
    at toy sizes) makes its missing file once, with plas-collect's recipe."""
    cfg = generating_dataset(tmp_path)
    data, files = load_transitions(cfg)
    assert files == [cfg.path] and len(data) > 150
    assert "making it with plas-collect's recipe" in capsys.readouterr().out
    _, meta, _ = arrays(cfg.path)
    assert meta["level"] == "medium-replay" and meta["agent_training_steps"] == 200
    load_transitions(cfg)  # cached: no second collection
    assert "making it" not in capsys.readouterr().out
    assert not list(tmp_path.rglob("*.log")), "Hydra's empty job log file"


def test_generate_for_a_dataset_of_another_env_fails_with_one_line(tmp_path):
    cfg = generating_dataset(tmp_path)
    cfg.env_id = "Walker2d-v5"
    with pytest.raises(DatasetError) as err:
        load_transitions(cfg)
    msg = str(err.value)
    assert "\n" not in msg and "Hopper-v5" in msg and "Walker2d-v5" in msg
    cfg.env_id, cfg.generate.collect.medium.max_steps = "Hopper-v5", -1
    with pytest.raises(DatasetError, match="dataset.generate.collect: setting 'medium.max_steps'"):
        load_transitions(cfg)
    assert not (tmp_path / "qs.hdf5").exists()


def test_concatenated_sources_keep_boundaries_and_lengths(tmp_path):

    a = write_d4rl_file(tmp_path / "a.hdf5", n=120, episode_len=40, seed=1)
    b = write_d4rl_file(tmp_path / "b.hdf5", n=90, episode_len=30, terminal_every=45, seed=2)
    ds = dataset_config(name="two", max_episode_steps=1000,
                        sources=[{"name": "a", "path": str(a), "d4rl_file": None},
                                 {"name": "b", "path": str(b), "d4rl_file": None}])
    data, files = load_transitions(ds)
    ra, rb = read_hdf5(a), read_hdf5(b)
    na, nb = int((~ra["timeouts"][:-1]).sum()), int((~rb["timeouts"][:-1]).sum())
    assert files == [str(a), str(b)] and len(data) == na + nb
    # no transition spans the two files: a's last kept transition leads to a's own next row
    np.testing.assert_array_equal(data.observations[na:], rb["observations"][:-1][~rb["timeouts"][:-1]])
    keep_a = ~ra["timeouts"][:-1]
    np.testing.assert_array_equal(data.next_observations[:na], ra["observations"][1:][keep_a])
    assert data.terminals[na:].sum() == rb["terminals"][:-1].sum()


def test_mismatched_dims_when_concatenating_fail_with_one_line(tmp_path):

    a = write_d4rl_file(tmp_path / "hopper.hdf5", n=60, obs_dim=11, act_dim=3)
    b = write_d4rl_file(tmp_path / "walker.hdf5", n=60, obs_dim=17, act_dim=6)
    ds = dataset_config(name="mixed", max_episode_steps=1000,
                        sources=[{"name": "hop", "path": str(a), "d4rl_file": None},
                                 {"name": "walk", "path": str(b), "d4rl_file": None}])
    with pytest.raises(DatasetError) as err:
        load_transitions(ds)
    msg = str(err.value)
    assert "\n" not in msg and "'walk'" in msg and "17/6" in msg and "11/3" in msg


def test_file_from_another_env_fails_with_one_line(replay_file, tmp_path):
    path, _ = replay_file
    wrong = tmp_path / "walker2d-medium-replay.hdf5"  # a Hopper file where walker2d's local copy belongs
    shutil.copy(path, wrong)
    ds = compose(["dataset=walker2d-medium-replay", "source=local", f"data_dir={tmp_path}",
                  "dataset.obs_dim=null", "dataset.action_dim=null"]).dataset
    with pytest.raises(DatasetError) as err:
        load_transitions(ds)
    msg = str(err.value)
    assert "\n" not in msg and "Hopper-v5" in msg and "Walker2d-v5" in msg and str(wrong) in msg


@pytest.mark.parametrize("override, words", [
    ({"env": "antmaze"}, ["setting 'env'", "antmaze", "hopper"]),
    ({"level": "medium-random"}, ["setting 'level'", "medium-replay"]),
    ({"size": "huge"}, ["setting 'size'", "small"]),
    ({"medium": {"max_steps": 0}}, ["setting 'medium.max_steps'"]),
    ({"medium": {"at_budget": "maybe"}}, ["setting 'medium.at_budget'"]),
])
def test_bad_settings_fail_with_one_line(tmp_path, override, words):
    with pytest.raises(CollectError) as err:
        collect(tiny(tmp_path, **override))
    msg = str(err.value)
    assert "\n" not in msg and all(w in msg for w in words), msg
    assert not (tmp_path / "work").exists()


def test_medium_not_reached_fails_with_one_line(tmp_path):
    with pytest.raises(CollectError) as err:
        collect(tiny(tmp_path, level="medium", medium={"max_steps": 100, "at_budget": "error"}))
    msg = str(err.value)
    assert "\n" not in msg and "medium.max_steps=100" in msg and "at_budget=use" in msg


def test_an_expert_budget_not_beyond_the_medium_point_fails_with_one_line(tmp_path):
    """SAC reached its medium point at step 300; an expert of expert.max_steps <= 300 would be the medium
    policy itself (a medium-expert file of one policy): refused, and no expert file is written."""
    collect(tiny(tmp_path, level="medium"))
    state = json.loads(next((tmp_path / "work").glob("Hopper-v5-sac-*/state.json")).read_text())
    assert state["medium"]["step"] == 300
    for budget in (300, 200):
        with pytest.raises(CollectError) as err:
            collect(tiny(tmp_path, level="expert", expert={"target_return": 1.0e9, "max_steps": budget}))
        msg = str(err.value)
        assert "\n" not in msg and f"'expert.max_steps' ({budget})" in msg and "(step 300)" in msg, msg
    assert not (tmp_path / "data" / "hopper-expert-small.hdf5").exists()
    assert json.loads(next((tmp_path / "work").glob("Hopper-v5-sac-*/state.json")).read_text()) == state


def test_hydra_config_composes_and_random_level(tmp_path):
    from hydra import compose, initialize_config_dir

    from plas.config import CONFIG_DIR

    out = tmp_path / "r.hdf5"
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("collect", [
            "env=hopper", "level=random", "size=small", f"out={out}", f"work_dir={tmp_path / 'work'}",
            "progress=false", "sizes.small.random=500", "max_episode_steps=50"])
    collect(cfg)
    data, meta, complete = arrays(out)
    assert complete and len(data["rewards"]) == 500 and meta["agent"] == "uniform-random"
    assert meta["policy_file"] == "null" and meta["agent_training_steps"] == 0
    assert meta["episodes"] >= 10 and data["timeouts"][:-1].sum() + data["terminals"].sum() >= 10


def test_console_script_bad_env_is_one_line(tmp_path):
    bad = subprocess.run(
        [sys.executable, "-m", "plas.cli.collect", "env=nowhere", f"work_dir={tmp_path / 'w'}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2
    assert len(bad.stderr.strip().splitlines()) == 1 and "unknown env 'nowhere'" in bad.stderr


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGKILL", "SIGTERM"])
def test_killed_collection_leaves_no_file_and_resumes(tmp_path, sig):
    """SIGKILL (no chance to clean up) or SIGTERM (a Slurm pre-emption: one line, exit code 143) in the middle
    of SAC training, then the same command again."""
    import os
    import signal
    import time

    out = tmp_path / "killed.hdf5"
    args = [sys.executable, "-m", "plas.cli.collect", "env=hopper", "level=medium-replay", f"out={out}",
            f"work_dir={tmp_path / 'work'}", "progress=false", "agent.net_arch=[16,16]",
            "agent.learning_starts=50", "agent.batch_size=32", "agent.buffer_size=5000", "eval.every=500",
            "eval.episodes=1", "checkpoint.every=100", "medium.target_return=1e9", "medium.at_budget=use",
            "medium.max_steps=3000", f"max_episode_steps={LIMIT}"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    state_file = None
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        found = list((tmp_path / "work").glob("Hopper-v5-sac-*/state.json"))
        if found and json.loads(found[0].read_text())["steps"] >= 200:
            state_file = found[0]
            break
        time.sleep(0.2)
    assert state_file is not None and proc.poll() is None, "the collection ended before it could be killed"
    os.kill(proc.pid, getattr(signal, sig))
    code = proc.wait()
    if sig == "SIGTERM":
        err = proc.stderr.read()
        assert code == 143 and "Traceback" not in err, err[-2000:]
        assert err.strip().splitlines()[-1] == (
            "plas-collect: interrupted by SIGTERM; run the same command again to "
            "resume from the last checkpoint"
        )
    killed_at = json.loads(state_file.read_text())["steps"]
    assert not out.exists() and 0 < killed_at < 3000
    again = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"at step {killed_at}" in again.stdout
    data, meta, complete = arrays(out)
    assert complete and len(data["observations"]) == 3000 and meta["agent_training_steps"] == 3000
    read_hdf5(out)
