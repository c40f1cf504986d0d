"""The Tables 4-5 domains: eval envs and the one flattening of dict observations, every config's env, refused
mismatched files, and each domain end to end on a Minari dataset made in the test with
minari.DataCollector."""

from __future__ import annotations

import csv
import json
import tempfile
from pathlib import Path

import gymnasium as gym
import h5py
import mujoco
import numpy as np
import pytest
from conftest import REPO, write_d4rl_file
from hydra import compose, initialize_config_dir

from plas.data.minari import make_random_dataset
from plas.data.sources import load_transitions
from plas.data.transitions import DatasetError
from plas.envs.evaluator import env_dims
from plas.envs.registry import PLAS_ENVS, make, register_robotics
from plas.envs.spaces import flatten_batch, obs_layout
from plas.train.runner import run

TABLE_4 = ["maze2d-umaze", "maze2d-medium", "maze2d-large", "antmaze-umaze", "antmaze-umaze-diverse",
           "antmaze-medium-play", "antmaze-medium-diverse", "antmaze-large-play", "antmaze-large-diverse"] + [
    f"{e}-{lv}" for lv in ("human", "cloned", "expert") for e in ("pen", "hammer", "door", "relocate")] + [
    "kitchen-complete", "kitchen-partial", "kitchen-mixed"]
D4RL_LIMITS = {
    "maze2d-umaze": 300,
    "maze2d-medium": 600,
    "maze2d-large": 800,
    "antmaze-umaze": 700,
    "antmaze-umaze-diverse": 700,
    "pen": 100,
    "hammer": 200,
    "door": 200,
    "relocate": 200,
    "kitchen": 280,
}
UNDER_1M = {"pen-human", "hammer-human", "door-human", "relocate-human", "pen-cloned", "pen-expert",
            "kitchen-complete", "kitchen-partial", "kitchen-mixed"}


def compose_cfg(overrides):
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        return compose("config", overrides=overrides)


def test_every_table_4_config_composes_with_its_env_limits_and_cvae_size():
    assert len(TABLE_4) == 24 and all((REPO / "conf" / "dataset" / f"{n}.yaml").is_file() for n in TABLE_4)
    dims = {}
    for name in TABLE_4:
        cfg = compose_cfg([f"dataset={name}"])
        ds = cfg.dataset
        assert ds.name == name and ds.minari_id.startswith("D4RL/")
        limit = D4RL_LIMITS.get(name, D4RL_LIMITS.get(name.split("-")[0], 1000))
        assert ds.max_episode_steps == limit, name
        assert list(cfg.cvae.hidden) == ([128, 128] if name in UNDER_1M else [750, 750]), name
        if ds.env_id not in dims:
            env = make(ds.env_id, ds.max_episode_steps)
            dims[ds.env_id] = (*env_dims(env), env.spec.max_episode_steps)
            env.close()
        obs_dim, act_dim, max_action, steps = dims[ds.env_id]
        assert (obs_dim, act_dim, max_action, steps) == (ds.obs_dim, ds.action_dim, ds.max_action, limit), (
            name
        )
        # only Adroit's D4RL files share their env's observation layout; the others are refused
        assert (ds.hdf5_mismatch is None) == name.startswith(("pen", "hammer", "door", "relocate")), name


@pytest.mark.parametrize("env_id", ["plas/PointMaze_UMaze_D4RL-v3", "plas/AntMaze_UMaze_D4RL-v4",
                                    "plas/FrankaKitchen_MicrowaveKettleLightSlider-v1", "AdroitHandDoor-v1"])
def test_the_env_and_the_data_flatten_dict_observations_the_same_way(env_id):
    raw, flat = make(env_id, flatten=False), make(env_id)
    o_raw, _ = raw.reset(seed=4)
    o_flat, _ = flat.reset(seed=4)
    assert flat.observation_space.shape == o_flat.shape
    # the data's path (plas.data.minari) on the same dict
    if isinstance(raw.observation_space, gym.spaces.Dict):
        assert o_flat.dtype == np.float32
        batch = {
            k: (
                np.asarray(v)[None]
                if not isinstance(v, dict)
                else {kk: np.asarray(vv)[None] for kk, vv in v.items()}
            )
            for k, v in o_raw.items()
        }
        np.testing.assert_array_equal(flatten_batch(raw.observation_space, batch)[0], o_flat)
        # ... which is Gymnasium's own flattening of the space
        np.testing.assert_allclose(gym.spaces.flatten(raw.observation_space, o_raw), o_flat, rtol=1e-6)
        assert [k for k, _ in obs_layout(raw.observation_space)][-1] == "observation"
    action = flat.action_space.sample()
    # float32, as the evaluator feeds the policy (a Box env is not wrapped)
    np.testing.assert_array_equal(flatten_batch(raw.observation_space, _batch(raw.step(action)[0]))[0],
                                  np.asarray(flat.step(action)[0], dtype=np.float32))


def _batch(obs):
    if isinstance(obs, dict):
        return {k: _batch(v) for k, v in obs.items()}
    return np.asarray(obs)[None]


def test_franka_kitchen_builds_and_reads_joints_right_with_this_mujoco():
    register_robotics()
    from gymnasium_robotics.utils import mujoco_utils

    env = gym.make("FrankaKitchen-v1")
    env.reset(seed=0)
    model, data = env.unwrapped.robot_env.model, env.unwrapped.robot_env.data
    for jid in range(model.njnt):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, jid)
        width = {int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4}.get(
            int(model.jnt_type[jid]), 1
        )
        start = model.jnt_qposadr[jid]
        np.testing.assert_array_equal(
            mujoco_utils.get_joint_qpos(model, data, name), data.qpos[start : start + width]
        )
    mujoco_utils.set_joint_qpos(model, data, "robot:panda0_joint2", 0.25)  # a hinge
    mujoco_utils.set_joint_qvel(model, data, "robot:panda0_joint2", -0.5)
    assert data.qpos[model.jnt_qposadr[1]] == 0.25 and data.qvel[model.jnt_dofadr[1]] == -0.5
    env.close()


def test_mismatched_hdf5_files_are_refused_and_adroit_ones_accepted(tmp_path):
    maze_file = write_d4rl_file(tmp_path / "maze2d-umaze-v1.hdf5", n=100, obs_dim=4, act_dim=2)
    for name in ("maze2d-umaze", "antmaze-umaze", "kitchen-mixed"):
        ds = compose_cfg([f"dataset={name}", f"dataset.path={maze_file}"]).dataset
        with pytest.raises(DatasetError, match=f"dataset '{name}': HDF5 files are refused here: D4RL's") as e:
            load_transitions(ds)
        assert "\n" not in str(e.value) and "dataset.minari_id" in str(e.value)
    pen_file = write_d4rl_file(tmp_path / "pen-human-v1.hdf5", n=200, obs_dim=45, act_dim=24, episode_len=100)
    data, files = load_transitions(compose_cfg(["dataset=pen-human", f"dataset.path={pen_file}"]).dataset)
    assert files == [str(pen_file)] and data.obs_dim == 45 and len(data) == 198  # two time-outs dropped


def test_a_minari_dataset_from_another_env_layout_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    # AntMaze v5's observation has contact forces (105-d): not the v4 layout (27-d) of Minari's D4RL antmaze
    # data
    make_random_dataset("D4RL/antmaze/umaze-v1", "AntMaze_UMaze-v5", episodes=1, max_episode_steps=3)
    ds = compose_cfg(["dataset=antmaze-umaze"]).dataset
    with pytest.raises(
        DatasetError,
        match=r"has observation layout .*'observation', \(105,\).* "
        r"env 'plas/AntMaze_UMaze_D4RL-v4' has .*'observation', \(27,\)",
    ):
        load_transitions(ds)


DOMAINS = [  # dataset config, env the data is collected in, Minari metadata refs (None = D4RL's), D4RL's refs
    ("maze2d-umaze", "plas/PointMaze_UMaze_D4RL-v3", (0.0, 50.0), None),
    ("antmaze-umaze", "plas/AntMaze_UMaze_D4RL-v4", None, (0.0, 1.0)),
    ("door-human", "AdroitHandDoor-v1", None, (-56.512833, 2880.5693087298737)),
    ("kitchen-mixed", "plas/FrankaKitchen_MicrowaveKettleBottomBurnerLight-v1", None, (0.0, 4.0)),
]


@pytest.mark.parametrize("name,env_id,meta_refs,d4rl_refs", DOMAINS, ids=[d[0] for d in DOMAINS])
def test_each_domain_trains_and_evaluates_end_to_end(
    tmp_path, monkeypatch, name, env_id, meta_refs, d4rl_refs
):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    run_domain(tmp_path, name, env_id, meta_refs, d4rl_refs, episode_steps=12, eval_episodes=1, train_steps=4)


@pytest.mark.slow
@pytest.mark.parametrize("name,env_id,meta_refs,d4rl_refs", DOMAINS, ids=[d[0] for d in DOMAINS])
def test_each_domain_with_d4rl_episode_limits(tmp_path, monkeypatch, name, env_id, meta_refs, d4rl_refs):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    limit = compose_cfg([f"dataset={name}"]).dataset.max_episode_steps
    run_domain(
        tmp_path, name, env_id, meta_refs, d4rl_refs, episode_steps=limit, eval_episodes=2, train_steps=50
    )


def run_domain(tmp_path, name, env_id, meta_refs, d4rl_refs, episode_steps, eval_episodes, train_steps):
    steps = episode_steps
    extra = {"ref_min_score": meta_refs[0], "ref_max_score": meta_refs[1]} if meta_refs else {}
    cfg = compose_cfg(
        [
            f"dataset={name}",
            "experiment=debug",
            f"cvae.steps={train_steps}",
            f"policy.steps={train_steps}",
            f"eval.every={train_steps}",
            f"eval.episodes={eval_episodes}",
            "eval.last_k=1",
            "log.every=2",
            f"checkpoint.every={train_steps}",
            f"dataset.max_episode_steps={steps}",
            f"cvae_cache_dir={tmp_path / 'cache'}",
        ]
    )
    made = make_random_dataset(
        cfg.dataset.minari_id, env_id, episodes=2, max_episode_steps=steps, seed=11, **extra
    )
    episodes = list(made.iterate_episodes())

    # data and env flatten the same way: the dataset's first observation is the env's reset with the same seed
    data, _ = load_transitions(cfg.dataset)
    env = make(cfg.dataset.env_id, steps)
    np.testing.assert_array_equal(data.observations[0], np.asarray(env.reset(seed=11)[0], dtype=np.float32))
    env.close()

    summary = run(cfg, tmp_path / "run")
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    # the file also carries its checksum
    assert {k: v for k, v in on_disk.items() if k != "sha256"} == summary
    rows = list(csv.DictReader(open(tmp_path / "run" / "eval.csv")))
    assert len(rows) == 1 and int(rows[0]["episodes"]) == eval_episodes
    lo, hi = meta_refs or d4rl_refs
    expect_transitions = sum(len(e.actions) - (not e.terminations[-1]) for e in episodes)  # qlearning
    assert summary["status"] == "completed" and summary["dataset"] == name
    assert summary["env_id"] == cfg.dataset.env_id and summary["transitions"] == expect_transitions
    assert summary["dataset_files"] == [str(Path(tmp_path / "minari" / cfg.dataset.minari_id))]
    assert summary["policy_steps_done"] == train_steps and summary["final_return"] == pytest.approx(
        float(rows[0]["return_mean"])
    )
    assert summary["final_normalized_score"] == pytest.approx(
        100 * (summary["final_return"] - lo) / (hi - lo)
    )
    if name.startswith(("antmaze", "kitchen")):  # success counts
        assert summary["final_return"] == int(summary["final_return"]) and 0 <= summary["final_return"] <= 4


def test_d4rl_layout_written_by_h5py_is_what_the_refusal_names(tmp_path):
    """The refusal is by config, not by guessing: a maze2d file of the env's own 8-d layout is still refused,
    and dataset.hdf5_mismatch=null (for a file you made in this env yourself) lets it through."""
    path = tmp_path / "own.hdf5"
    write_d4rl_file(path, n=60, obs_dim=8, act_dim=2, episode_len=30)
    with h5py.File(path) as f:
        assert f["observations"].shape == (60, 8)
    with pytest.raises(DatasetError, match="refused"):
        load_transitions(compose_cfg(["dataset=maze2d-umaze", f"dataset.path={path}"]).dataset)
    data, _ = load_transitions(compose_cfg(["dataset=maze2d-umaze", f"dataset.path={path}",
                                            "dataset.hdf5_mismatch=null"]).dataset)
    assert data.obs_dim == 8


def test_plas_registered_envs_are_d4rl_tasks():
    register_robotics()
    for env_id, (base, _, steps) in PLAS_ENVS.items():
        spec = gym.spec(env_id)
        assert spec.entry_point == gym.spec(base).entry_point and spec.max_episode_steps == steps
    kitchen = gym.make("plas/FrankaKitchen_MicrowaveKettleBottomBurnerLight-v1").unwrapped
    assert sorted(kitchen.tasks_to_complete) == sorted(
        ["microwave", "kettle", "bottom burner", "light switch"]
    )
    ant = gym.make("plas/AntMaze_UMaze_D4RL-v4").unwrapped
    ant.reset(seed=0)
    assert ant.continuing_task is False  # an episode ends at the goal: its return is a success (0 or 1)


@pytest.mark.parametrize("env_id", ["plas/PointMaze_UMaze_D4RL-v3", "plas/AntMaze_UMaze_D4RL-v4"])
def test_a_maze_env_leaves_no_model_file_in_the_system_temp_folder(env_id):
    """gymnasium-robotics writes the maze's XML to <temp>/ant_maze<time>.xml and keeps it; plas.envs.make
    removes it once MuJoCo has read it, and the env still runs."""
    temp = Path(tempfile.gettempdir())
    before = set(temp.glob("ant_maze*.xml"))
    env = make(env_id)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()
    assert set(temp.glob("ant_maze*.xml")) == before
