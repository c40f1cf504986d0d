"""D4RL's recipe, level by level: settings checks, the SAC run, rollouts, metadata, the atomic HDF5 write."""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import shutil
import time
from importlib.metadata import PackageNotFoundError, version
from importlib.util import find_spec
from pathlib import Path

import h5py
import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf

from plas.config import CONFIG_DIR
from plas.data.collect.preflight import (
    CollectError,
    check_disk_space,
    check_out,
    check_work_dir,
    row_bytes,
    used,
)
from plas.data.collect.record import concat, cut, make_env, rollout
from plas.data.collect.sac import TrainingRun, load_sac
from plas.data.d4rl import read_hdf5
from plas.data.d4rl_write import write_d4rl_hdf5
from plas.data.scores import reference_scores
from plas.data.transitions import DatasetError
from plas.utils import file_lock, resolve_path

LEVELS = ("random", "medium", "medium-replay", "expert", "medium-expert")
CONFIG_FILE = Path(CONFIG_DIR) / "collect.yaml"


# numpy seeds from [0, 2**32 - 1]; the SAC run reseeds with seed + its step count on resume
SEED_LIMIT = 2**32 - 1
OPEN_GROUPS = ("envs", "sizes")  # conf/collect.yaml's groups that take new keys (an env, a size)


def _check_keys(node: dict, ref: dict, prefix: str = "") -> None:
    """Every key is one of conf/collect.yaml's (new ones only under envs and sizes)."""
    for key, value in node.items():
        path = f"{prefix}{key}"
        if key not in ref:
            near = difflib.get_close_matches(path, list(_keys(ref, prefix)), n=1, cutoff=0.75)
            hint = f"did you mean '{near[0]}'?" if near else "conf/collect.yaml lists every setting"
            raise CollectError(f"unknown setting '{path}' ({hint})")
        if isinstance(value, dict) and isinstance(ref[key], dict) and path not in OPEN_GROUPS:
            _check_keys(value, ref[key], f"{path}.")


def _keys(ref: dict, prefix: str = ""):
    for key, value in ref.items():
        yield f"{prefix}{key}"
        if isinstance(value, dict):
            yield from _keys(value, f"{prefix}{key}.")


def _number(cfg: DictConfig, key: str, ok, says: str, optional: bool = False) -> None:
    value = OmegaConf.select(cfg, key)
    if value is None and optional:
        return
    if (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)
            or not ok(value)):
        raise CollectError(f"setting '{key}' must be {'null or ' if optional else ''}a finite number"
                           f"{' ' + says if says else ''}, got {value!r}")


def check_settings(cfg: DictConfig) -> None:
    """The settings' keys, types and ranges that Plan does not derive names from."""
    _check_keys({k: v for k, v in OmegaConf.to_container(cfg, resolve=False).items() if k != "hydra"},
                load_config_container())
    for key in ("seed", "max_episode_steps", "medium.max_steps", "expert.max_steps", "eval.every",
                "eval.episodes", "checkpoint.every", "agent.learning_starts", "agent.batch_size",
                "agent.buffer_size", "agent.train_freq", "agent.gradient_steps", "agent.torch_threads"):
        value = OmegaConf.select(cfg, key)
        if isinstance(value, bool) or not isinstance(value, int) or value < (0 if key == "seed" else 1):
            raise CollectError(f"setting '{key}' must be a {'non-negative' if key == 'seed' else 'positive'} "
                               f"integer, got {value!r}")
    steps = max(int(cfg.medium.max_steps), int(cfg.expert.max_steps))
    if int(cfg.seed) + steps > SEED_LIMIT:
        raise CollectError(f"setting 'seed' must be at most {SEED_LIMIT - steps} (numpy's seed range, less "
                           f"the {steps} SAC steps the run reseeds with), got {cfg.seed}")
    _number(cfg, "medium.fraction", lambda v: 0 < v <= 1, "in (0, 1]")
    _number(cfg, "agent.learning_rate", lambda v: v > 0, "> 0")
    _number(cfg, "agent.tau", lambda v: 0 < v <= 1, "in (0, 1]")
    _number(cfg, "agent.gamma", lambda v: 0 <= v <= 1, "in [0, 1]")
    for key in ("medium.target_return", "expert.target_return"):
        _number(cfg, key, lambda v: True, "", optional=True)
    arch = OmegaConf.select(cfg, "agent.net_arch")
    if not isinstance(arch, ListConfig) or not arch or not all(_positive_int(h) for h in arch):
        raise CollectError("setting 'agent.net_arch' must be a non-empty list of positive integers, got "
                           f"{arch!r}")
    if not isinstance(cfg.progress, bool):
        raise CollectError(f"setting 'progress' must be true or false, got {cfg.progress!r}")
    device = cfg.agent.device
    if not isinstance(device, str) or not (device in ("auto", "cpu", "cuda") or device.startswith("cuda:")):
        raise CollectError(f"setting 'agent.device' must be auto, cpu or cuda, got {device!r}")


def _positive_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v > 0


class Plan:
    """The checked settings of one collection and the names derived from them."""

    def __init__(self, cfg: DictConfig):
        env, level, size = str(cfg.env), str(cfg.level), str(cfg.size)
        if env not in cfg.envs:
            raise CollectError(f"setting 'env': unknown env '{env}' (known: {', '.join(cfg.envs)}; add one "
                               "under envs: in conf/collect.yaml)")
        if level not in LEVELS:
            raise CollectError(f"setting 'level' must be one of {', '.join(LEVELS)}, got '{level}'")
        if size not in cfg.sizes:
            raise CollectError(f"setting 'size' must be one of {', '.join(cfg.sizes)}, got '{size}'")
        if str(cfg.medium.at_budget) not in ("error", "use"):
            raise CollectError("setting 'medium.at_budget' must be error or use, got "
                               f"'{cfg.medium.at_budget}'")
        check_settings(cfg)
        for lvl in ("random", "medium", "expert"):
            n = cfg.sizes[size].get(lvl)
            if isinstance(n, bool) or not isinstance(n, int) or n < 2:
                raise CollectError(f"setting 'sizes.{size}.{lvl}' must be an integer >= 2, got {n!r}")
        self.cfg, self.env, self.level, self.size = cfg, env, level, size
        self.env_id = str(cfg.envs[env].env_id)
        self.seed = int(cfg.seed)
        self.max_episode_steps = int(cfg.max_episode_steps)
        try:
            self.ref_min, self.ref_max = reference_scores(f"{env}-medium")
        except KeyError:
            self.ref_min = self.ref_max = None
            if cfg.medium.target_return is None or cfg.expert.target_return is None:
                raise CollectError(f"env '{env}' has no D4RL reference returns: set medium.target_return and "
                                   "expert.target_return") from None
        self.medium_target = float(cfg.medium.target_return if cfg.medium.target_return is not None
                                   else float(cfg.medium.fraction) * self.ref_max)
        self.expert_target = float(cfg.expert.target_return if cfg.expert.target_return is not None
                                   else self.ref_max)
        self.name = f"{env}-{level}" + ("-small" if size != "full" and level != "medium-replay" else "")
        self.out = resolve_path(cfg.out) if cfg.out else resolve_path(cfg.data_dir) / f"{self.name}.hdf5"
        self.work_dir = resolve_path(cfg.work_dir)
        agent = OmegaConf.to_container(cfg.agent, resolve=True)
        spec = {"env_id": self.env_id, "seed": self.seed, "agent": agent,
                "eval": OmegaConf.to_container(cfg.eval), "max_episode_steps": self.max_episode_steps,
                "medium_target": self.medium_target}
        self.agent = agent
        self.run_key = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:12]
        self.run_folder = self.work_dir / f"{self.env_id}-sac-seed{self.seed}-{self.run_key}"

    def with_level(self, level: str) -> Plan:
        cfg = self.cfg.copy()
        cfg.level, cfg.out = level, None
        cfg.data_dir = str(self.out.parent)
        return Plan(cfg)

    def normalize(self, value: float | None) -> float | None:
        if value is None or self.ref_min is None:
            return None
        return 100.0 * (value - self.ref_min) / (self.ref_max - self.ref_min)

    def training(self):
        c = self.cfg
        return TrainingRun(self.run_folder, self.env_id, self.seed, self.agent, c.eval.every, c.eval.episodes,
                           c.checkpoint.every, self.max_episode_steps, self.medium_target)


def is_complete(path: Path) -> bool:
    if not path.is_file():
        return False
    try:
        with h5py.File(path, "r") as f:
            return bool(f.attrs.get("complete", False))
    except OSError:
        return False


def versions() -> dict[str, str]:
    out = {}
    for pkg in ("plas", "stable-baselines3", "gymnasium", "mujoco", "torch", "numpy", "h5py"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out


def space_needed(plan: Plan) -> list[tuple[Path, int, str]]:
    """(folder, bytes, what for) of everything the collection writes, less what an interrupted one left: the
    dataset (and, for medium-expert, its two parts) beside `out`; the SAC run's records of every step, its
    copy of the medium replay data and the rollouts' chunks in `work_dir`."""
    c = plan.cfg
    try:
        env = make_env(plan.env_id, plan.max_episode_steps)
    except Exception as e:  # gymnasium raises several types for unknown ids / missing extras
        raise CollectError(f"setting 'envs.{plan.env}.env_id': cannot make env '{plan.env_id}' "
                           f"({e})") from None
    row = row_bytes(env)
    env.close()
    n = {lvl: int(c.sizes[plan.size].get(lvl)) for lvl in ("random", "medium", "expert")}
    sac = {"random": 0, "medium": int(c.medium.max_steps), "medium-replay": int(c.medium.max_steps),
           "expert": int(c.expert.max_steps)}
    sac["medium-expert"] = max(sac["medium"], sac["expert"])
    data = {**n, "medium-replay": sac["medium-replay"], "medium-expert": 2 * (n["medium"] + n["expert"])}
    rollouts = {**n, "medium-replay": 0, "medium-expert": n["medium"] + n["expert"]}
    work = row * (2 * sac[plan.level] + rollouts[plan.level]) + (10_000_000 if sac[plan.level] else 0)
    work -= used(plan.run_folder) + used(_rollout_dir(plan))
    return [(plan.out.parent, row * data[plan.level], f"{data[plan.level]} transitions of data"),
            (plan.work_dir, work, "the SAC run's records and rollouts" if sac[plan.level] else "the rollout")]


def collect(cfg: DictConfig) -> Path:
    """Make the dataset `cfg` describes (reusing a complete file, a finished or interrupted SAC run and an
    interrupted rollout); returns its path. Its output path, work folder and the disk space it needs are
    checked first."""
    plan = Plan(cfg)
    if check_out(plan.out, plan.env_id, plan.level, plan.size):
        print(f"[plas-collect] {plan.out} exists and is complete; nothing to do (delete it to make it again)",
              flush=True)
        return plan.out
    check_work_dir(plan.work_dir)
    check_disk_space(space_needed(plan))
    start = time.time()
    # medium-expert's parts first: each takes the run's lock itself (flock does not nest)
    parts = [collect(plan.with_level(lvl).cfg) for lvl in ("medium", "expert")] \
        if plan.level == "medium-expert" else []
    # SAC levels share their training run: one collection per run at a time; the others lock only their file
    lock = plan.run_folder.name if plan.level in ("medium", "medium-replay", "expert") else \
        f"{plan.out.name}-{hashlib.sha256(str(plan.out).encode()).hexdigest()[:8]}"
    with file_lock(plan.work_dir / f"{lock}.lock"):
        if is_complete(plan.out):  # made by another job while this one waited
            return plan.out
        arrays, meta = _make(plan, parts)
        meta["collect_seconds"] = round(time.time() - start, 1)
        print(f"[plas-collect] writing {plan.out} ({len(arrays['observations'])} transitions)", flush=True)
        write_d4rl_hdf5(plan.out, arrays, meta)
    shutil.rmtree(_rollout_dir(plan), ignore_errors=True)
    b, s = meta["behaviour_return_mean"], meta["behaviour_normalized_score"]
    print(f"[plas-collect] {plan.out.stem}: {len(arrays['observations'])} transitions, {meta['episodes']} "
          f"episodes, behaviour return {b if b is None else round(b, 1)} (normalised "
          f"{s if s is None else round(s, 1)}); {plan.out}", flush=True)
    return plan.out


def _rollout_dir(plan: Plan) -> Path:
    where = hashlib.sha256(str(plan.out).encode()).hexdigest()[:8]
    return plan.work_dir / f"rollout-{plan.name}-{plan.run_key}-{where}"


def _finished_returns(arrays: dict[str, np.ndarray], max_episode_steps: int) -> list[float]:
    """Returns of the episodes that ended in the data: a terminal, or a time-out at the episode limit
    (a time-out before the limit marks a cut, not an end)."""
    returns, acc, t = [], 0.0, 0
    for r, term, tout in zip(arrays["rewards"], arrays["terminals"], arrays["timeouts"], strict=True):
        acc, t = acc + float(r), t + 1
        if term or tout:
            if term or t == max_episode_steps:
                returns.append(acc)
            acc, t = 0.0, 0
    return returns


def _policy_act(path: Path, plan: Plan):
    model = load_sac(path, plan.env_id, plan.max_episode_steps, plan.agent)
    # The behaviour is SAC's stochastic policy (sampled actions), as a behaviour policy acts.
    return lambda obs: model.predict(obs, deterministic=False)[0]


def _make(plan: Plan, part_files: list[Path]) -> tuple[dict[str, np.ndarray], dict]:
    c = plan.cfg
    meta = {"env_id": plan.env_id, "env_version": plan.env_id.rsplit("-", 1)[-1], "level": plan.level,
            "size": plan.size, "d4rl_name": f"{plan.env}-{plan.level}", "seed": plan.seed,
            "max_episode_steps": plan.max_episode_steps, "ref_min_score": plan.ref_min,
            "ref_max_score": plan.ref_max, "versions": versions(),
            "made_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    n_rollout = c.sizes[plan.size].get(plan.level)
    if plan.level == "random":
        arrays, _ = rollout(plan.env_id, int(n_rollout), plan.seed, plan.max_episode_steps,
                            _rollout_dir(plan), None, int(c.checkpoint.every), desc=f"random {plan.env_id}")
        meta.update(agent="uniform-random", agent_training_steps=0, behaviour_eval_return_mean=None,
                    policy_file=None)
    elif plan.level == "medium-expert":
        parts, sources = [], []
        for level, path in zip(("medium", "expert"), part_files, strict=True):
            with h5py.File(path, "r") as f:
                part = {k: np.asarray(f[k][()]) for k in ("observations", "actions", "rewards", "terminals",
                                                          "timeouts", "next_observations", "infos/qpos",
                                                          "infos/qvel")}
                sub_meta = {k: f[f"metadata/{k}"][()] for k in ("agent_training_steps",
                                                                "behaviour_eval_return_mean")}
            read_hdf5(path)  # the loader's checks
            if level == "medium":  # D4RL's medium-expert: medium cut at its last episode end, then expert
                part = _drop_cut_episode(part, plan.max_episode_steps)
            parts.append(part)
            sources.append({"file": str(path), "level": level, "transitions": len(part["observations"]),
                            "agent_training_steps": int(sub_meta["agent_training_steps"]),
                            "behaviour_eval_return_mean": _num(sub_meta["behaviour_eval_return_mean"])})
        arrays = concat(parts)
        meta.update(agent="stable-baselines3 SAC", sources=sources,
                    agent_training_steps=[s["agent_training_steps"] for s in sources],
                    behaviour_eval_return_mean=[s["behaviour_eval_return_mean"] for s in sources],
                    policy_file=[str(plan.with_level(lvl).out.with_suffix(".policy.zip"))
                                 for lvl in ("medium", "expert")])
    else:
        run = plan.training()
        if plan.level in ("medium", "medium-replay"):
            state = run.train("medium", int(c.medium.max_steps), progress=bool(c.progress),
                              medium_at_budget=str(c.medium.at_budget) == "use")
            point, policy = state["medium"], run.medium_policy
            if point is None:
                best = max((e[1] for e in state["evals"]), default=None)
                raise CollectError(
                    f"{plan.env_id}: SAC did not reach the medium return {plan.medium_target:.0f} within "
                    f"medium.max_steps={c.medium.max_steps} (best evaluation {best}); raise "
                    "medium.max_steps, or set medium.at_budget=use to take the policy at the budget")
        else:
            medium = run.state()["medium"]
            if medium is not None and int(c.expert.max_steps) <= int(medium["step"]):
                raise CollectError(
                    f"setting 'expert.max_steps' ({c.expert.max_steps}) is not beyond the medium point of "
                    f"the SAC run in {run.folder} (step {medium['step']}): the expert would be the medium "
                    "policy; raise expert.max_steps above it")
            state = run.train("expert", int(c.expert.max_steps), expert_target=plan.expert_target,
                              progress=bool(c.progress))
            point, policy = state["expert"], run.expert_policy
        meta.update(agent="stable-baselines3 SAC", agent_settings=plan.agent,
                    agent_training_steps=point["step"], behaviour_eval_return_mean=point["eval_return_mean"],
                    behaviour_point=point["why"], medium_target_return=plan.medium_target,
                    training_run=str(run.folder),
                    training_seconds=point.get("seconds", state["seconds"]))
        if plan.level == "medium-replay":
            arrays = run.medium_replay()
        else:
            arrays, _ = rollout(plan.env_id, int(n_rollout), plan.seed, plan.max_episode_steps,
                                _rollout_dir(plan), _policy_act(policy, plan),
                                int(c.checkpoint.every), desc=f"{plan.level} {plan.env_id}")
        policy_copy = plan.out.with_suffix(".policy.zip")  # saved with the data, to roll it out again later
        policy_copy.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(policy, policy_copy)
        meta["policy_file"] = str(policy_copy)
    for key in ("infos/qpos", "infos/qvel"):  # one dtype in every file, whichever records it came from
        arrays[key] = arrays[key].astype(np.float64)
    returns = _finished_returns(arrays, plan.max_episode_steps)
    behaviour = float(np.mean(returns)) if returns else None
    meta.update(episodes=len(returns), behaviour_return_mean=behaviour,
                behaviour_normalized_score=plan.normalize(behaviour))
    return arrays, meta


def _drop_cut_episode(part: dict[str, np.ndarray], max_episode_steps: int) -> dict[str, np.ndarray]:
    """A rollout's episodes are all whole except perhaps the last (cut at the size): drop that one."""
    ends = np.nonzero(part["terminals"] | part["timeouts"])[0]
    start = int(ends[-2]) + 1 if len(ends) > 1 else 0
    last_is_whole = part["terminals"][-1] or len(part["terminals"]) - start == max_episode_steps
    if last_is_whole or len(ends) < 2:
        return part
    return cut(part, start)


def _num(value):
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str):
        return None if value == "null" else float(value)
    return float(value)


def load_config_container() -> dict:
    """conf/collect.yaml's keys and values (without its hydra: block), unresolved."""
    ref = OmegaConf.to_container(OmegaConf.load(CONFIG_FILE), resolve=False)
    ref.pop("hydra", None)
    return ref


def collect_keys() -> list[str]:
    """Every key of conf/collect.yaml (dotted), for the near miss of an unknown one."""
    return list(_keys(load_config_container()))


def load_config(overrides: dict | None = None) -> DictConfig:
    """conf/collect.yaml (without its hydra: block) with `overrides` merged: for callers outside Hydra."""
    cfg = OmegaConf.load(CONFIG_FILE)
    cfg.pop("hydra", None)
    if overrides:
        cfg = OmegaConf.merge(cfg, overrides)
    return cfg


def collect_for_dataset(ds: DictConfig, path: Path) -> Path:
    """Make a `plas` dataset's missing file with plas-collect's recipe: conf/collect.yaml merged with the
    dataset's `generate.collect` settings; the SAC run is kept beside the file (a re-run resumes it)."""
    if find_spec("stable_baselines3") is None:
        raise DatasetError(f"dataset '{ds.name}': making {path} needs stable-baselines3 (pip install -e "
                           "'.[collect]')")
    gen = ds.generate
    settings = OmegaConf.to_container(gen.collect, resolve=True)
    settings.update(level=str(gen.level), seed=int(gen.seed), out=str(path))
    settings.setdefault("work_dir", str(Path(path).parent / "collect"))
    cfg = load_config(settings)
    if str(cfg.env) not in cfg.envs:
        raise DatasetError(f"dataset '{ds.name}': dataset.generate.collect.env '{cfg.env}' is not one of "
                           f"{', '.join(cfg.envs)}")
    if ds.env_id and str(cfg.envs[str(cfg.env)].env_id) != str(ds.env_id):
        raise DatasetError(f"dataset '{ds.name}': dataset.generate.collect.env '{cfg.env}' is "
                           f"{cfg.envs[str(cfg.env)].env_id}, but dataset.env_id is {ds.env_id}")
    print(f"[plas] dataset {ds.name}: {path} is missing; making it with plas-collect's recipe "
          f"(SAC in {cfg.envs[str(cfg.env)].env_id}, level {cfg.level})", flush=True)
    try:
        return collect(cfg)
    except CollectError as e:  # the plas app reports DatasetErrors as one line
        raise DatasetError(f"dataset '{ds.name}': dataset.generate.collect: {e}") from None
