"""Everything a run needs, checked and loaded before anything is written: settings, data, env sizes,
references.

The composed config becomes the schema's typed object once, at the edge (`typed`): below it the run reads
typed fields. The data layer (plas.data) reads its section as a DictConfig (`dataset_node`)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import h5py
from omegaconf import DictConfig, OmegaConf

from plas.config import Config, SettingError, to_config, validate
from plas.data.sources import fingerprint, load_transitions, reference_returns
from plas.data.transitions import DatasetError, check_reward_scale
from plas.envs.evaluator import env_dims, make_env

# The appendix (MuJoCo hyper-parameters): a (750, 750) CVAE by default, "for datasets smaller than 1e6
# transitions such as the medium-replay datasets, we use (128, 128)". Counted as D4RL counts a dataset's
# transitions: the rows of its files (qlearning then drops the last step of each time-limited episode, so a
# 1e6-row file trains on fewer than 1e6).
LARGE_DATA = 1_000_000


def appendix_cvae_width(rows: int) -> list[int]:
    """The appendix's CVAE hidden sizes for a dataset of `rows` transitions."""
    return [750, 750] if rows >= LARGE_DATA else [128, 128]


def dataset_rows(files: list[str], transitions: int) -> int:
    """The rows of the dataset's HDF5 files (their `observations`); a source that is not one (a Minari
    folder) counts its transitions."""
    rows = 0
    for name in files:
        path = Path(name)
        if path.is_file():
            with h5py.File(path, "r") as f:
                rows += len(f["observations"])
        else:
            return transitions
    return rows


def typed(cfg: DictConfig | Config) -> Config:
    """The run's settings as the schema's typed object: a composed config is checked (SettingError, one line)
    and converted (plas.config.to_config); a Config is already both."""
    if isinstance(cfg, Config):
        return cfg
    validate(cfg)
    return to_config(cfg)


def dataset_node(settings: Config) -> DictConfig:
    """The dataset section as the data layer reads it (a DictConfig of the same, resolved, values)."""
    return OmegaConf.structured(settings.dataset)


class RunInputs:
    """The validated settings, the transitions and the files they came from, the action bound, the reference
    returns and whether there is an env to evaluate in. Raises SettingError / DatasetError (one line)."""

    def __init__(self, cfg: DictConfig | Config):
        self.cfg = settings = typed(cfg)
        self.dataset = ds = dataset_node(settings)
        self.data, self.files = load_transitions(ds)
        check_reward_scale(self.data.rewards, settings.policy.discount, ", ".join(self.files))
        self.max_action = settings.dataset.max_action
        self.ref = reference_returns(ds, announce=True)
        self.evaluate = bool(ds.env_id) and settings.eval.episodes > 0
        if self.evaluate:
            self._check_env(settings)
        self.fingerprint = fingerprint(self.data)
        self._said: list[int] | None = None

    def sized(self, settings: Config) -> Config:
        """The settings a run trains with: `cvae.size_rule: appendix` replaces cvae.hidden by the appendix's
        width for this data's size (said once per width; settings without the rule are returned as they
        are). The settings digest stays that of the settings as given: the rule, not the width it picks."""
        if settings.cvae.size_rule != "appendix":
            return settings
        rows = dataset_rows(self.files, len(self.data))
        hidden = appendix_cvae_width(rows)
        if hidden != self._said:
            print(f"[plas] cvae.size_rule=appendix: {rows} transitions in the data, so cvae.hidden={hidden}",
                  flush=True)
            self._said = hidden
        return dataclasses.replace(settings, cvae=dataclasses.replace(settings.cvae, hidden=hidden))

    def _check_env(self, settings: Config) -> None:
        ds = settings.dataset
        try:
            env = make_env(ds.env_id, ds.max_episode_steps)
        except Exception as e:  # gymnasium raises several types for unknown ids / missing extras
            raise SettingError(f"setting 'dataset.env_id': cannot make env '{ds.env_id}' ({e})") from None
        obs_dim, act_dim, env_max_action = env_dims(env)
        env.close()
        if (obs_dim, act_dim) != (self.data.obs_dim, self.data.action_dim):
            raise DatasetError(
                f"dataset '{ds.name}' ({', '.join(self.files)}) has obs/action sizes {self.data.obs_dim}/"
                f"{self.data.action_dim} but env '{ds.env_id}' has {obs_dim}/{act_dim}")
        if not math.isclose(env_max_action, self.max_action):
            raise SettingError(f"setting 'dataset.max_action' is {self.max_action} but env '{ds.env_id}' "
                               f"has actions in [-{env_max_action}, {env_max_action}]")

    def normalize(self, raw: float) -> float | None:
        """D4RL's normalised score of a return (None without reference returns)."""
        if self.ref is None:
            return None
        lo, hi = self.ref
        return 100.0 * (raw - lo) / (hi - lo)
