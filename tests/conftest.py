"""Shared test helpers: tiny datasets in D4RL's exact layout, written by the tests themselves."""

from __future__ import annotations

import logging
import os
import random
import signal
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from postgres_helpers import postgres_server, postgres_url, postgres_with_password  # noqa: F401 (fixtures)
from slurm_cluster import slurm_cluster  # noqa: F401 (a fixture)

from plas.algo import make_cvae_trainer, make_policy_trainer
from plas.config import CVAEConfig, DatasetConfig, PerturbationConfig, PolicyConfig

# The tests use tiny networks, for which one thread is fastest (and 2 cores are shared by the pytest run).
torch.set_num_threads(1)

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session", autouse=True)
def private_system_temp(tmp_path_factory):
    """The system temp folder, for this process and the commands the tests start, is one inside the session's
    own: what libraries put there on their own (wandb's debug log, torch's caches, and what plas already
    removes itself: SB3's logger folders, gymnasium-robotics' maze XML files) never reaches the machine's
    /tmp."""
    folder = tmp_path_factory.mktemp("system-temp")
    saved = os.environ.get("TMPDIR"), tempfile.tempdir
    os.environ["TMPDIR"], tempfile.tempdir = str(folder), str(folder)
    yield folder
    if saved[0] is None:
        os.environ.pop("TMPDIR", None)
    else:
        os.environ["TMPDIR"] = saved[0]
    tempfile.tempdir = saved[1]


def dataset_config(**values):
    """A dataset config as a composed run has it (every key of the schema, its defaults), with these
    values."""
    return OmegaConf.merge(OmegaConf.structured(DatasetConfig), values)


def cvae_trainer(cvae, lr: float, kl_weight: float, precision: str = "fp32", impl: str = "fast"):
    """A CVAE trainer with these settings (the rest are the schema's defaults)."""
    return make_cvae_trainer(cvae, CVAEConfig(lr=lr, kl_weight=kl_weight, precision=precision, impl=impl))


def policy_trainer(
    cvae,
    state_dim: int,
    action_dim: int,
    *,
    hidden,
    perturbation_hidden,
    max_latent_action: float,
    epsilon: float,
    actor_lr: float,
    critic_lr: float,
    discount: float,
    tau: float,
    lmbda: float,
    precision: str = "fp32",
    impl: str = "fast",
):
    """A policy trainer with these settings, spelled as keywords for the tests' readability."""
    policy = PolicyConfig(
        hidden=list(hidden),
        actor_lr=actor_lr,
        critic_lr=critic_lr,
        discount=discount,
        tau=tau,
        lmbda=lmbda,
        max_latent_action=max_latent_action,
        precision=precision,
        impl=impl,
    )
    return make_policy_trainer(cvae, state_dim, action_dim, policy,
                               PerturbationConfig(epsilon=epsilon, hidden=list(perturbation_hidden)))


def write_d4rl_file(path: Path, n: int = 300, obs_dim: int = 11, act_dim: int = 3, episode_len: int = 50,
                    *, timeouts: bool = True, next_obs: bool = True, column_shape: bool = False,
                    dtype=np.float32, terminal_every: int | None = None, seed: int = 0) -> Path:
    """A file laid out like D4RL's v2 locomotion files (keys, dtypes, shapes), with time-limited episodes of
    `episode_len` steps and optional true terminals every `terminal_every` steps."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, obs_dim)).astype(dtype)
    next_o = np.roll(obs, -1, axis=0) + 0.01
    actions = rng.uniform(-1, 1, size=(n, act_dim)).astype(dtype)
    rewards = rng.normal(size=n).astype(dtype)
    term = np.zeros(n, dtype=bool)
    tout = np.zeros(n, dtype=bool)
    t = 0
    for i in range(n):
        t += 1
        if terminal_every and t == terminal_every:
            term[i] = True
            t = 0
        elif t == episode_len:
            tout[i] = True
            t = 0
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f["observations"] = obs
        f["actions"] = actions
        f["rewards"] = rewards[:, None] if column_shape else rewards
        f["terminals"] = term[:, None] if column_shape else term
        if timeouts:
            f["timeouts"] = tout
        if next_obs:
            f["next_observations"] = next_o.astype(dtype)
        f["infos/qpos"] = rng.normal(size=(n, 6))
        f["infos/qvel"] = rng.normal(size=(n, 6))
    return path


@pytest.fixture
def d4rl_file(tmp_path):
    return write_d4rl_file(tmp_path / "data" / "tiny.hdf5")


@pytest.fixture
def plas_env(tmp_path):
    """Environment for running the real `plas` command with every output in tmp_path."""
    env = dict(os.environ)
    env["PLAS_CVAE_CACHE"] = str(tmp_path / "cvae_cache")
    env["PLAS_DATA_DIR"] = str(tmp_path / "datasets")
    env["PYTHONUNBUFFERED"] = "1"
    return env


PLAS = [sys.executable, "-m", "plas"]


def search_args(data: Path, *extra: str) -> list[str]:
    """The overrides of a small Optuna search over max latent action (`+sweep=optuna-mla`, debug sizes) on the
    D4RL-layout file `data`, then `extra`."""
    return ["-m", "+sweep=optuna-mla", "experiment=debug", "dataset=hopper-medium", f"dataset.path={data}",
            "seed=0", "eval.episodes=1", *extra]


@dataclass
class Done:
    """How a command called in-process ended: its exit code (0 when main() returned) and what it printed."""

    code: int | str
    out: str
    err: str

    @property
    def err_lines(self) -> list[str]:
        return self.err.strip().splitlines()


def _logging_state():
    loggers = [logging.getLogger()] + [lg for lg in logging.Logger.manager.loggerDict.values()
                                        if isinstance(lg, logging.Logger)]
    return {lg: (list(lg.handlers), lg.level, lg.disabled, lg.propagate) for lg in loggers}


@pytest.fixture
def command(monkeypatch, capsys):
    """`command(main, *argv, prog=..., cwd=..., env={...})`: a console script's main() (plas.cli.train:main,
    plas.cli.batched:main, ..., analysis.__main__:main) called in this process with sys.argv = [prog, *argv],
    as the installed script calls it; returns Done(exit code, stdout, stderr). What the command changes is put
    back after: Hydra's global state, the signal handlers, the working directory, the environment (env: values
    set for the call, None removes one), sys.stdout/stderr, sys.excepthook, the logging handlers and levels
    (Hydra configures logging), the random generators a run seeds and torch's flush-denormal mode."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig

    def call(main, *argv, prog: str = "plas", cwd: Path | None = None, env: dict | None = None) -> Done:
        saved_env, saved_cwd = dict(os.environ), os.getcwd()
        saved_streams, saved_hook = (sys.stdout, sys.stderr), sys.excepthook
        saved_signals = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
        saved_logging = _logging_state()
        saved_random = torch.get_rng_state(), np.random.get_state(), random.getstate()
        monkeypatch.setattr(sys, "argv", [prog, *(str(a) for a in argv)])
        for key, value in (env or {}).items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = str(value)
        GlobalHydra.instance().clear()
        saved_hydra_config = HydraConfig.instance().cfg
        capsys.readouterr()
        code = 0
        try:
            if cwd is not None:
                os.chdir(cwd)
            main()
        except SystemExit as e:
            code = 0 if e.code is None else e.code
        finally:
            GlobalHydra.instance().clear()
            HydraConfig.instance().cfg = saved_hydra_config
            os.chdir(saved_cwd)
            os.environ.clear()
            os.environ.update(saved_env)
            sys.stdout, sys.stderr = saved_streams
            sys.excepthook = saved_hook
            torch.set_rng_state(saved_random[0])
            np.random.set_state(saved_random[1])
            random.setstate(saved_random[2])
            torch.set_flush_denormal(False)  # (a run's flush_denormals=true sets it process-wide)
            for s, h in saved_signals.items():
                signal.signal(s, h)
            for lg in _logging_state():
                if lg not in saved_logging:
                    for h in lg.handlers:
                        h.close()
                    lg.handlers, lg.disabled = [], False
            for lg, (handlers, level, disabled, propagate) in saved_logging.items():
                for h in lg.handlers:
                    if h not in handlers:
                        h.close()
                lg.handlers, lg.disabled, lg.propagate = handlers, disabled, propagate
                lg.setLevel(level)
        captured = capsys.readouterr()
        return Done(code, captured.out, captured.err)

    return call
