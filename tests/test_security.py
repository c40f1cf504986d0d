"""Security: opening a file never runs its code, and no secret lands in a run's outputs.

A policy checkpoint, a cached CVAE and a partial CVAE crafted so that unpickling them would create a marker
file (with plas's checksum, as anyone can compute it, and without) are refused in one line naming the file,
and the marker never appears. A small Optuna search against a real PostgreSQL server that requires a password,
given in the storage URL: the trials reach the study, and the password is in no file under the sweep
directory, no log and no console line."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import optuna
import pytest
import torch
from conftest import PLAS, write_d4rl_file
from optuna.trial import TrialState
from postgres_helpers import ESCAPED, PASSWORD

from plas.cli.train import main as train_main
from plas.config import compose
from plas.files import UnsafeFile, save_torch
from plas.sweeps.search import PASSWORD_ENV, connection_url, without_password
from plas.train.cvae_cache import cache_paths, cvae_key
from plas.train.prepare import RunInputs
from plas.train.runner import run
from plas.utils import mask_secrets


class Marker:
    """Unpickling this calls open(path, "w"): a file appears (a harmless stand-in for any code)."""

    def __init__(self, path: Path):
        self.path = str(path)

    def __reduce__(self):
        return open, (self.path, "w")


def crafted(marker: Path) -> dict:
    """What a plas file holds, with the marker inside."""
    return {"trainer": {"policy": Marker(marker)}, "cvae": Marker(marker), "step": 10, "evals": [],
            "generator": torch.zeros(8, dtype=torch.uint8), "torch_rng": torch.get_rng_state()}


def write(obj, path: Path, checksum: bool) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if checksum:
        save_torch(obj, path)
    else:
        torch.save(obj, path)


@pytest.fixture
def setup(tmp_path):
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=300)
    overrides = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=1",
                 f"cvae_cache_dir={tmp_path / 'cache'}"]
    cfg = compose(overrides)
    inputs = RunInputs(cfg)
    d = inputs.data
    key = cvae_key(inputs.fingerprint, cfg, d.obs_dim, d.action_dim, inputs.max_action)
    return cfg, overrides, cache_paths(cfg, key)


@pytest.mark.parametrize("checksum", [True, False], ids=["with-checksum", "plain-torch-save"])
@pytest.mark.parametrize("which", ["checkpoint", "cached CVAE", "partial CVAE"])
def test_a_file_whose_unpickling_runs_code_is_refused_in_one_line(setup, tmp_path, which, checksum):
    cfg, _, (cached, partial, _) = setup
    marker = tmp_path / "marker"
    run_dir = tmp_path / "run"
    path = {"checkpoint": run_dir / "checkpoints" / "policy.pt", "cached CVAE": cached,
            "partial CVAE": partial}[which]
    write(crafted(marker), path, checksum)
    with pytest.raises(UnsafeFile) as e:
        run(cfg, run_dir)
    message = str(e.value)
    assert "\n" not in message and message.startswith(f"{path}: ") and "refused" in message
    assert not marker.exists()
    # nothing written; the file is left as it is
    assert not (run_dir / "summary.json").exists() and path.is_file()


def test_the_crafted_file_would_run_code_if_loaded_unsafely(tmp_path):
    """The marker is real: torch.load(weights_only=False), what the loaders did, creates it."""
    marker = tmp_path / "marker"
    write(crafted(marker), tmp_path / "x.pt", checksum=True)
    torch.load(tmp_path / "x.pt", weights_only=False)
    assert marker.exists()


def test_plas_refuses_an_unsafe_cache_entry_with_one_line_and_exit_2(setup, tmp_path, plas_env, command):
    """plas's main() in-process, as the console script calls it."""
    _, overrides, (cached, _, _) = setup
    marker = tmp_path / "marker"
    write(crafted(marker), cached, checksum=True)
    run_dir = tmp_path / "run"
    done = command(train_main, *overrides, f"hydra.run.dir={run_dir}",
                   env={k: plas_env[k] for k in ("PLAS_CVAE_CACHE", "PLAS_DATA_DIR")})
    assert done.code == 2, done.err
    [line] = done.err_lines
    assert line.startswith(f"plas: error: {cached}: holds more than tensors, numbers and strings")
    assert not marker.exists() and not run_dir.exists()  # refused before anything was written


# ---- secrets -------------------------------------------------------------------------------------------
def test_storage_urls_are_masked_and_passwords_travel_apart():
    url = "postgresql+psycopg2://plas:p%40ss%2Fw%3Ard@127.0.0.1:5432/optuna"
    assert mask_secrets(f"hydra.sweeper.storage={url} x") == \
        "hydra.sweeper.storage=postgresql+psycopg2://plas:***@127.0.0.1:5432/optuna x"
    assert mask_secrets("sqlite:////tmp/optuna.db postgresql://plas@db/optuna") == \
        "sqlite:////tmp/optuna.db postgresql://plas@db/optuna"
    bare, password = without_password(url)
    assert bare == "postgresql+psycopg2://plas@127.0.0.1:5432/optuna" and password == "p@ss/w:rd"
    assert without_password(bare) == (bare, None)
    os.environ[PASSWORD_ENV] = password
    try:
        assert connection_url(bare) == url
        assert connection_url("postgresql://other:pw@h/db") == "postgresql://other:pw@h/db"  # its own wins
    finally:
        del os.environ[PASSWORD_ENV]
    assert connection_url(bare) == bare  # without the variable: libpq's own means (PGPASSWORD, ~/.pgpass)


def test_a_search_with_a_password_in_the_storage_url_writes_it_nowhere(
    tmp_path, plas_env, postgres_with_password
):
    bare = postgres_with_password
    url = bare.replace("plas@", f"plas:{ESCAPED}@")
    env = {
        k: v for k, v in plas_env.items() if k not in ("PGPASSWORD", "PGPASSFILE", "PGSERVICE", PASSWORD_ENV)
    }
    env["PGPASSFILE"] = str(tmp_path / "no-pgpass")  # (not the user's ~/.pgpass)
    with pytest.raises(Exception, match="password"):  # the server does require the password
        optuna.storages.RDBStorage(bare).get_all_studies()
    data = write_d4rl_file(tmp_path / "data" / "hopper.hdf5")
    sweep = tmp_path / "sweep"
    r = subprocess.run([*PLAS, "-m", "+sweep=optuna-mla", "experiment=debug", "dataset=hopper-medium",
                        f"dataset.path={data}", "seed=0", "eval.episodes=1", f"hydra.sweep.dir={sweep}",
                        f"hydra.sweeper.storage={url}", "hydra/sweeper/sampler=grid",
                        "policy.max_latent_action=choice(0.5,1.0)", "hydra/sweeper/pruner=none",
                        "hydra.sweeper.n_trials=2"], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    # the trials reached the study (each reported its two evaluations through its own connection)
    [name] = optuna.get_all_study_names(storage=url)
    trials = optuna.load_study(study_name=name, storage=url).get_trials()
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 2
    assert all(len(t.intermediate_values) == 2 for t in trials)
    assert "plas:***@127.0.0.1" in r.stdout  # the URL is shown, masked
    console = r.stdout + r.stderr
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert len([p for p in files if p.parent.name == ".hydra"]) >= 6 and (sweep / "multirun.yaml").is_file()
    assert any(p.suffix == ".log" for p in files) and (sweep / "trials.csv").is_file()
    for secret in (PASSWORD, ESCAPED):
        assert secret not in console
        leaks = [p for p in files if secret.encode() in p.read_bytes()]
        assert not leaks, f"the password is in {leaks}"
