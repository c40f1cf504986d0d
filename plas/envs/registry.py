"""Evaluation envs by id: Gymnasium's, gymnasium-robotics' (with D4RL's tasks registered on top), and the env
a local Minari dataset records for evaluation (`minari:<dataset id>`); dict observations flattened as the
data's."""

from __future__ import annotations

import functools
import os
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np  # noqa: F401

from plas.envs.spaces import FlattenDict

ROBOTICS_HINT = "install the robotics extra: pip install -e '.[robotics]'"

# The D4RL evaluation tasks of Tables 4-5, registered on top of gymnasium-robotics' maze and kitchen envs.
# Mazes: D4RL's fixed goal cells (row, col of the maze_map; D4RL's maze2d/antmaze 'G' and antmaze's target),
# antmaze also D4RL's fixed start cell; maze2d resets anywhere (as D4RL's maze2d). Reward/termination:
# maze2d keeps going after reaching the goal (reward 1 per step there, as D4RL's maze2d), antmaze ends at the
# goal (return = success, as D4RL's antmaze), kitchen removes each task when done and ends when all are done
# (return = number of tasks done, as D4RL's kitchen).
R, G = "r", "g"
_UMAZE = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 1, 1, 0, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]
_MEDIUM = [[1, 1, 1, 1, 1, 1, 1, 1], [1, 0, 0, 1, 1, 0, 0, 1], [1, 0, 0, 1, 0, 0, 0, 1],
           [1, 1, 0, 0, 0, 1, 1, 1], [1, 0, 0, 1, 0, 0, 0, 1], [1, 0, 1, 0, 0, 1, 0, 1],
           [1, 0, 0, 0, 1, 0, 0, 1], [1, 1, 1, 1, 1, 1, 1, 1]]
_LARGE = [[1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1], [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 1],
          [1, 0, 1, 1, 0, 1, 0, 1, 0, 1, 0, 1], [1, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1],
          [1, 0, 1, 1, 1, 1, 0, 1, 1, 1, 0, 1], [1, 0, 0, 1, 0, 1, 0, 0, 0, 0, 0, 1],
          [1, 1, 0, 1, 0, 1, 0, 1, 0, 1, 1, 1], [1, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1],
          [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]]


def _with(maze: list[list], cells: dict[tuple[int, int], str]) -> list[list]:
    out = [list(row) for row in maze]
    for (r, c), v in cells.items():
        if out[r][c] != 0:
            raise ValueError(f"maze cell {(r, c)} is a wall")
        out[r][c] = v
    return out


_KITCHEN_COMPLETE = ["microwave", "kettle", "light switch", "slide cabinet"]  # D4RL kitchen-complete/partial
_KITCHEN_MIXED = ["microwave", "kettle", "bottom burner", "light switch"]  # D4RL kitchen-mixed

# plas id -> (gymnasium-robotics base id, kwargs over the base's, D4RL's episode limit)
PLAS_ENVS: dict[str, tuple[str, dict, int]] = {
    "plas/PointMaze_UMaze_D4RL-v3": ("PointMaze_UMaze-v3", {"maze_map": _with(_UMAZE, {(1, 1): G}),
                                                            "continuing_task": True,
                                                            "reset_target": False}, 300),
    "plas/PointMaze_Medium_D4RL-v3": ("PointMaze_Medium-v3", {"maze_map": _with(_MEDIUM, {(6, 6): G}),
                                                              "continuing_task": True,
                                                              "reset_target": False}, 600),
    "plas/PointMaze_Large_D4RL-v3": ("PointMaze_Large-v3", {"maze_map": _with(_LARGE, {(7, 9): G}),
                                                            "continuing_task": True,
                                                            "reset_target": False}, 800),
    "plas/AntMaze_UMaze_D4RL-v4": ("AntMaze_UMaze-v4", {"maze_map": _with(_UMAZE, {(1, 1): R, (3, 1): G}),
                                                        "continuing_task": False}, 700),
    "plas/AntMaze_Medium_D4RL-v4": ("AntMaze_Medium-v4", {"maze_map": _with(_MEDIUM, {(1, 1): R, (6, 6): G}),
                                                          "continuing_task": False}, 1000),
    "plas/AntMaze_Large_D4RL-v4": ("AntMaze_Large-v4", {"maze_map": _with(_LARGE, {(1, 1): R, (7, 9): G}),
                                                        "continuing_task": False}, 1000),
    "plas/FrankaKitchen_MicrowaveKettleLightSlider-v1": (
        "FrankaKitchen-v1", {"tasks_to_complete": _KITCHEN_COMPLETE}, 280),
    "plas/FrankaKitchen_MicrowaveKettleBottomBurnerLight-v1": (
        "FrankaKitchen-v1", {"tasks_to_complete": _KITCHEN_MIXED}, 280),
}


_ROBOTICS_PREFIXES = ("plas/", "PointMaze", "AntMaze", "AdroitHand", "FrankaKitchen")


def _ensure_registered(env_id: str) -> None:
    """Register gymnasium-robotics' envs when an id needs them; an unknown id of another kind is left to
    gym.make's own error."""
    if env_id in gym.registry:
        return
    try:
        register_robotics()
    except RuntimeError:
        if env_id.startswith(_ROBOTICS_PREFIXES):
            raise


def _mujoco_enum_fix() -> None:
    """gymnasium-robotics 1.4.2's get_joint_qpos/qvel test `model.jnt_type[i] in (mjJNT_HINGE, mjJNT_SLIDE)`.
    From mujoco 3.12 on (4.x included), `mjtJoint.__eq__(numpy.int32)` is False (only `numpy.int32 == enum`,
    the other way round, is True), so `in` fails for every hinge and FrankaKitchen-v1 cannot be built. Where
    that is the case, replace the four joint helpers with ones that compare plain ints (same addresses, same
    sizes)."""
    import mujoco
    from gymnasium_robotics.utils import mujoco_utils

    hinge = mujoco.mjtJoint.mjJNT_HINGE
    if np.int32(int(hinge)) in (hinge,) or getattr(mujoco_utils, "_plas_fixed", False):
        return
    kinds = {int(mujoco.mjtJoint.mjJNT_FREE): (7, 6), int(mujoco.mjtJoint.mjJNT_BALL): (4, 3),
             int(mujoco.mjtJoint.mjJNT_HINGE): (1, 1), int(mujoco.mjtJoint.mjJNT_SLIDE): (1, 1)}

    def joint(model, name):
        joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert joint_id != -1, f"Joint with name '{name}' is not part of the model!"
        return joint_id, kinds[int(model.jnt_type[joint_id])]

    def get_joint_qpos(model, data, name):
        joint_id, (nq, _) = joint(model, name)
        start = model.jnt_qposadr[joint_id]
        return data.qpos[start:start + nq].copy()

    def get_joint_qvel(model, data, name):
        joint_id, (_, nv) = joint(model, name)
        start = model.jnt_dofadr[joint_id]
        return data.qvel[start:start + nv].copy()

    def set_joint_qpos(model, data, name, value):
        joint_id, (nq, _) = joint(model, name)
        start = model.jnt_qposadr[joint_id]
        data.qpos[start:start + nq] = np.asarray(value).reshape(nq) if nq > 1 else value

    def set_joint_qvel(model, data, name, value):
        joint_id, (_, nv) = joint(model, name)
        start = model.jnt_dofadr[joint_id]
        data.qvel[start:start + nv] = np.asarray(value).reshape(nv) if nv > 1 else value

    mujoco_utils.get_joint_qpos, mujoco_utils.get_joint_qvel = get_joint_qpos, get_joint_qvel
    mujoco_utils.set_joint_qpos, mujoco_utils.set_joint_qvel = set_joint_qpos, set_joint_qvel  # same check
    mujoco_utils._plas_fixed = True


@functools.cache
def register_robotics() -> None:
    """Register gymnasium-robotics' envs and plas' D4RL task variants (once per process)."""
    try:
        import gymnasium_robotics
    except ImportError:
        raise RuntimeError(f"gymnasium-robotics is not installed ({ROBOTICS_HINT})") from None
    gym.register_envs(gymnasium_robotics)
    _mujoco_enum_fix()
    for env_id, (base, kwargs, steps) in PLAS_ENVS.items():
        if env_id not in gym.registry:
            spec = gym.spec(base)
            gym.register(env_id, entry_point=spec.entry_point, kwargs={**spec.kwargs, **kwargs},
                         max_episode_steps=steps)


MINARI_PREFIX = "minari:"


def minari_datasets_root() -> Path:
    """Minari's own rule: $MINARI_DATASETS_PATH, else ~/.minari/datasets."""
    return Path(os.environ.get("MINARI_DATASETS_PATH", Path.home() / ".minari" / "datasets")).expanduser()


@functools.cache
def _minari_eval_spec(minari_id: str, root: str) -> gym.envs.registration.EnvSpec:
    try:
        import minari
    except ImportError:
        raise RuntimeError(f"Minari datasets need the `minari` package ({ROBOTICS_HINT})") from None
    if not (Path(root) / minari_id / "data").is_dir():
        raise FileNotFoundError(f"Minari dataset '{minari_id}' not found at {Path(root) / minari_id}")
    dataset = minari.load_dataset(minari_id, download=False)
    # Minari keeps the env meant for evaluation apart from the one that collected the data, when they differ
    return dataset._eval_env_spec or dataset.spec.env_spec


def make(env_id: str, max_episode_steps: int | None = None, flatten: bool = True,
         render_mode: str | None = None) -> gym.Env:
    """The env for `env_id` (a Gymnasium id, a gymnasium-robotics id, one of PLAS_ENVS, or
    `minari:<dataset id>` for the evaluation env that a local Minari dataset records) with D4RL's (or the
    given) episode limit; dict observations flattened as the data's."""
    kwargs: dict = {"max_episode_steps": max_episode_steps} if max_episode_steps else {}
    if render_mode:
        kwargs["render_mode"] = render_mode
    if env_id.startswith(MINARI_PREFIX):
        spec = _minari_eval_spec(env_id[len(MINARI_PREFIX):], str(minari_datasets_root()))
        _ensure_registered(spec.id)
        env = gym.make(spec, **kwargs)
    else:
        _ensure_registered(env_id)
        env = gym.make(env_id, **kwargs)
    _remove_maze_xml(env)
    if flatten and isinstance(env.observation_space, gym.spaces.Dict):
        env = FlattenDict(env)
    return env


def _remove_maze_xml(env: gym.Env) -> None:
    """gymnasium-robotics 1.4.2's maze envs write their MuJoCo model to `<system temp>/ant_maze<time>.xml`
    (beside, not inside, the TemporaryDirectory they open) and never remove it: one file per env made, for
    every evaluation. MuJoCo has read it once the env exists, so it goes here."""
    inner = getattr(env.unwrapped, "ant_env", None) or getattr(env.unwrapped, "point_env", None)
    path = Path(str(getattr(inner, "fullpath", "")))
    if (path.name.startswith("ant_maze") and path.suffix == ".xml"
            and path.parent == Path(tempfile.gettempdir())):
        path.unlink(missing_ok=True)




def steps_per_second(env_id: str, steps: int = 2000, seed: int = 0) -> float:
    """Random-action steps per second of the env as plas evaluates in it (flattened observations)."""
    env = make(env_id, None)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    env.close()
    return steps / (time.perf_counter() - start)


if __name__ == "__main__":  # python -m plas.envs.registry [ENV_ID ...]: how fast each eval env steps here
    for name in sys.argv[1:] or ["plas/PointMaze_UMaze_D4RL-v3", "plas/AntMaze_UMaze_D4RL-v4",
                                 "AdroitHandDoor-v1",
                                 "plas/FrankaKitchen_MicrowaveKettleBottomBurnerLight-v1"]:
        print(f"{name}: {steps_per_second(name):.0f} random steps/s", flush=True)
