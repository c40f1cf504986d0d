"""Local Minari datasets (no download) as plas Transitions: episodes to transitions, dict observations
flattened as the eval env's (plas.envs.spaces), and reference returns from the dataset's metadata."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from plas.data.scores import reference_scores
from plas.data.transitions import DatasetError, Transitions
from plas.envs.registry import ROBOTICS_HINT, make, minari_datasets_root
from plas.envs.spaces import flatten_batch, obs_layout


def _minari():
    try:
        import minari
    except ImportError:
        raise DatasetError(f"Minari datasets need the `minari` package ({ROBOTICS_HINT})") from None
    return minari



def dataset_dir(minari_id: str, name: str) -> Path:
    """The local folder of a Minari dataset; a missing one is one line naming the id and where it was looked
    for."""
    path = minari_datasets_root() / minari_id
    if not (path / "data").is_dir():
        raise DatasetError(
            f"dataset '{name}': Minari dataset '{minari_id}' not found at {path} (plas never downloads: run "
            f"`minari download {minari_id}` where there is a network and copy it there, or set "
            "MINARI_DATASETS_PATH)")
    return path


def open_dataset(minari_id: str, name: str):
    dataset_dir(minari_id, name)
    try:
        return _minari().load_dataset(minari_id, download=False)
    except FileNotFoundError as e:  # raced with a deletion, or an unreadable folder
        raise DatasetError(f"dataset '{name}': {e}") from None


def episodes_to_transitions(episodes, observation_space, mode: str, where: str) -> Transitions:
    """Minari episodes -> transitions. An episode of N steps has N+1 observations (the reset one first), N
    actions, rewards, terminations, truncations. Step t is (o_t, a_t, r_t, o_{t+1}, done = terminations[t]).
    `qlearning` (D4RL's qlearning_dataset, the paper's setting) drops the last step of an episode that did not
    terminate (a time-out or a cut), as D4RL drops its final steps; `next_observations` keeps it with
    done = 0, so the critic bootstraps through the time-out."""
    if mode not in ("qlearning", "next_observations"):
        raise DatasetError(f"dataset.transitions must be 'qlearning' or 'next_observations', got '{mode}'")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "act", "rew", "next", "term")}
    for ep in episodes:
        eid = getattr(ep, "id", "?")
        obs = flatten_batch(observation_space, ep.observations)
        acts = np.asarray(ep.actions, dtype=np.float32).reshape(len(ep.actions), -1)
        n = len(acts)
        rew = np.asarray(ep.rewards, dtype=np.float32).reshape(-1)
        term = np.asarray(ep.terminations, dtype=bool).reshape(-1)
        trunc = np.asarray(ep.truncations, dtype=bool).reshape(-1)
        if len(obs) != n + 1 or not (len(rew) == len(term) == len(trunc) == n):
            raise DatasetError(f"{where}: episode {eid} has {len(obs)} observations, {n} actions, {len(rew)} "
                               f"rewards, {len(term)} terminations, {len(trunc)} truncations (Minari: N+1 "
                               "observations, N of the rest)")
        if n == 0:
            continue
        if term[:-1].any():
            raise DatasetError(f"{where}: episode {eid} terminates at step {int(np.argmax(term))} before its "
                               f"end (step {n - 1})")
        keep = n if (mode == "next_observations" or term[-1]) else n - 1
        parts["obs"].append(obs[:keep])
        parts["next"].append(obs[1:keep + 1])
        parts["act"].append(acts[:keep])
        parts["rew"].append(rew[:keep])
        parts["term"].append(term[:keep].astype(np.float32))
    if not parts["obs"]:
        raise DatasetError(f"{where}: no episode with a step to learn from")
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    for key in ("obs", "act", "rew", "next"):
        if not np.isfinite(cat[key]).all():
            raise DatasetError(f"{where}: NaN or inf values in the {key} of "
                               f"{int((~np.isfinite(cat[key])).sum())} entries")
    return Transitions(cat["obs"], cat["act"], cat["rew"], cat["next"], cat["term"])


def check_layout(name: str, minari_id: str, data_space, env_id: str | None) -> None:
    """The data's observation leaves (keys, order, shapes) must be the eval env's, or the flattened vectors
    would mean different things even where their sizes agree."""
    if not env_id:
        return
    try:
        env = make(str(env_id), flatten=False)
    except Exception as e:  # gymnasium raises several types for unknown ids / missing extras
        raise DatasetError(f"dataset '{name}': cannot make env '{env_id}' to check the data against "
                           f"({e})") from None
    env_layout = obs_layout(env.observation_space)
    env.close()
    data_layout = obs_layout(data_space)
    if data_layout != env_layout:
        raise DatasetError(f"dataset '{name}': Minari dataset '{minari_id}' has observation layout "
                           f"{data_layout}, env '{env_id}' has {env_layout}")


def load(ds, src) -> Transitions:
    """Transitions of the Minari dataset `src.minari_id` (`src` is the dataset config or one of its
    sources)."""
    name, minari_id = str(src.name), str(src.minari_id)
    dataset = open_dataset(minari_id, name)
    where = f"Minari dataset '{minari_id}' ({dataset_dir(minari_id, name)})"
    space = dataset.observation_space
    check_layout(name, minari_id, space, ds.env_id)
    return episodes_to_transitions(dataset.iterate_episodes(), space, str(ds.transitions), where)


def metadata_references(minari_id: str) -> tuple[float, float] | None:
    """(ref_min_score, ref_max_score) from a local dataset's metadata, or None when it carries none."""
    path = minari_datasets_root() / minari_id
    if not (path / "data").is_dir():
        return None
    meta = _minari().load_dataset(minari_id, download=False).storage.metadata
    lo, hi = meta.get("ref_min_score"), meta.get("ref_max_score")
    if lo is None or hi is None:
        return None
    return float(lo), float(hi)


def d4rl_name(minari_id: str) -> str | None:
    """The D4RL dataset a Minari id re-creates, for D4RL's reference returns: 'mujoco/hopper/medium-v0' ->
    'hopper-medium', 'D4RL/pointmaze/umaze-v2' -> 'maze2d-umaze', 'D4RL/door/human-v2' -> 'door-human'."""
    m = re.fullmatch(r"(?:mujoco|D4RL)/([\w-]+)/([\w-]+?)(?:-v\d+)?", minari_id)
    if not m:
        return None
    env, level = m.groups()
    return f"{'maze2d' if env == 'pointmaze' else env}-{level}"


def references(ds) -> tuple[tuple[float, float], str] | None:
    """Reference returns for a Minari-backed dataset: the dataset's metadata, else D4RL's for the dataset's
    name, else D4RL's for the D4RL dataset the id re-creates. Returns ((min, max), where they came from)."""
    minari_id = str(ds.minari_id)
    meta = metadata_references(minari_id)
    if meta is not None:
        return meta, f"Minari metadata of {minari_id}"
    for candidate in (str(ds.name), d4rl_name(minari_id)):
        if candidate:
            try:
                return reference_scores(candidate), f"D4RL reference returns of {candidate}"
            except KeyError:
                pass
    return None


def make_random_dataset(minari_id: str, env_id: str, episodes: int, max_episode_steps: int, seed: int = 0,
                        **create_kwargs):
    """A small local Minari dataset of uniform-random episodes in `env_id` (any id plas.envs.registry.make
    knows), made with Minari's own DataCollector: for smoke tests of a dataset config without its real
    data."""
    collector = _minari().DataCollector(make(env_id, max_episode_steps, flatten=False))
    collector.action_space.seed(seed)
    for ep in range(episodes):
        collector.reset(seed=seed + ep)
        done = False
        while not done:
            _, _, terminated, truncated, _ = collector.step(collector.action_space.sample())
            done = terminated or truncated
    for key, value in (("algorithm_name", "uniform random actions"), ("author", "plas"),
                       ("author_email", "-"),
                       ("description", f"{episodes} uniform-random episodes in {env_id}"),
                       ("eval_env", collector.env.spec)):
        create_kwargs.setdefault(key, value)
    dataset = collector.create_dataset(dataset_id=minari_id, **create_kwargs)
    collector.close()
    return dataset
