"""The decoder baseline of every run: the CVAE's decoder alone at z = 0 (the policy PLAS starts from, a
behaviour-cloning policy), evaluated with the same episodes and seeds as the policy's evaluations once per
CVAE and evaluation setting, and kept beside the cached CVAE so that every run reusing the CVAE reuses it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from plas.algo.networks import CVAE, DecoderPolicy
from plas.config import Config
from plas.envs.evaluator import Evaluator
from plas.files import DamagedFile, read_json, write_json
from plas.utils import file_lock, remove_stale_tmp, resolve_path


def _spec(cfg: Config) -> str:
    """What the baseline's numbers depend on besides the CVAE: the env, the episodes and their seeds."""
    return json.dumps({"env_id": cfg.dataset.env_id, "episodes": cfg.eval.episodes,
                       "seed": cfg.seed, "max_episode_steps": cfg.dataset.max_episode_steps}, sort_keys=True)


def baseline_path(cfg: Config, key: str) -> Path:
    return resolve_path(cfg.cvae_cache_dir) / f"cvae-{key}.baseline.json"


def _read(path: Path) -> dict:
    """The cached evaluations; none (they are made again) where the file is missing or damaged."""
    try:
        return read_json(path)
    except FileNotFoundError:
        return {}
    except (OSError, DamagedFile) as e:
        print(f"[plas] decoder baseline: {e}; discarded (evaluated again)", flush=True)
        return {}


def decoder_baseline(cfg: Config, cvae: CVAE, key: str, evaluator: Evaluator, normalize) -> dict:
    """{return_mean, return_std, normalized_score, episodes, returns, reused}: read from the cache when this
    CVAE was already evaluated with these episodes, else evaluated and added to it."""
    path, spec = baseline_path(cfg, key), _spec(cfg)
    with file_lock(path.with_suffix(".lock")) as locked:
        if locked:  # no other process writes this file now: a temporary file of it is a killed writer's
            remove_stale_tmp(path.parent, [path.name])
        entries = _read(path)
        if spec in entries and isinstance(entries[spec], dict):
            return {**entries[spec], "reused": True}
        with torch.no_grad():
            returns = evaluator(DecoderPolicy(cvae))
        row = {"return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
               "normalized_score": normalize(float(np.mean(returns))), "episodes": len(returns),
               "returns": [float(r) for r in returns]}
        entries[spec] = row
        try:
            write_json(entries, path)
        except OSError as e:  # a read-only cache: the run still has its number
            print(f"[plas] decoder baseline: not cached ({path}: {e.strerror})", flush=True)
    return {**row, "reused": False}
