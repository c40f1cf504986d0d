"""Several Optuna workers on one study, against a real PostgreSQL server (the session's,
tests/postgres_helpers.py; through postgresql+psycopg2://, while the password test in tests/test_security.py
uses the plain postgresql:// URL the docs show) and on one SQLite file: shared trials, a failing trial,
resume. Both slow (minutes here)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import optuna
import pytest
from conftest import PLAS, search_args, write_d4rl_file
from optuna.trial import TrialState

from plas.sweeps.search import ERROR_ATTR, counts_towards_budget

GRID = (0.5, 1.0, 2.0, -1.0)  # -1.0 is an invalid max latent action: that trial fails
# The first pass asks for 3 of the 4 grid points. A worker that starts first can take the failing trial (it
# ends at once) and one valid trial before it asks again, and each valid trial trains 400 policy steps: so the
# other worker, started at the same moment, always gets a trial even when a loaded machine starts it late.


def worker_cmd(tmp_path: Path, worker: str, storage: str, n_trials: int) -> list[str]:
    data = tmp_path / "data" / "hopper.hdf5"
    if not data.is_file():
        write_d4rl_file(data)
    # each worker has its own sweep directory, as on separate machines; only the study is shared
    return [
        *PLAS,
        *search_args(data),
        "policy.steps=400",
        "eval.every=200",
        f"hydra.sweep.dir={tmp_path / worker}",
        f"hydra.sweeper.storage={storage}",
        "hydra/sweeper/sampler=grid",
        f"policy.max_latent_action=choice({','.join(map(str, GRID))})",
        "hydra/sweeper/pruner=none",
        "hydra.sweeper.heartbeat_interval=2",
        f"hydra.sweeper.n_trials={n_trials}",
    ]


def two_workers_then_resume(tmp_path: Path, plas_env: dict, storage: str) -> None:
    procs = [subprocess.Popen(worker_cmd(tmp_path, w, storage, 3), env=plas_env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for w in ("a", "b")]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], "\n".join(o[-2000:] for o in outs)
    # both workers' study: its name ends with their settings digest
    [name] = optuna.get_all_study_names(storage)
    study = optuna.load_study(study_name=name, storage=storage)
    trials = study.get_trials()
    # the two workers together ran the study's budget (one more at most, when both asked at the same moment)
    assert 3 <= sum(counts_towards_budget(t) for t in trials) <= 4
    assert all(t.state.is_finished() for t in trials)
    assert len({t.user_attrs["plas_worker"] for t in trials}) == 2  # both workers took trials
    assert all(f"[plas-optuna] trial {t.number} " in outs[0] + outs[1] for t in trials)

    # Resume: the same command with a larger budget continues the study; one worker finishes the grid.
    r = subprocess.run(worker_cmd(tmp_path, "a", storage, 4), env=plas_env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"{len(trials)} trials so far, target 4" in r.stdout
    after = optuna.load_study(study_name=name, storage=storage).get_trials()
    assert [(t.number, t.state) for t in after[:len(trials)]] == [(t.number, t.state) for t in trials]
    assert sorted(t.params["policy.max_latent_action"] for t in after) == sorted(GRID)
    for t in after:
        if t.params["policy.max_latent_action"] < 0:  # the failing trial is recorded as failed; the rest ran
            assert t.state == TrialState.FAIL and "policy.max_latent_action" in t.user_attrs[ERROR_ATTR]
        else:
            assert t.state == TrialState.COMPLETE, t.user_attrs
            assert t.value is not None and len(t.intermediate_values) == 2


# (1-4 min here) tests/test_security.py's password search keeps a real PostgreSQL search in the default run
@pytest.mark.slow
def test_two_workers_on_one_postgresql_study_with_a_failing_trial_and_resume(
    tmp_path, plas_env, postgres_url
):
    postgres_url = postgres_url.replace("postgresql://", "postgresql+psycopg2://")  # the older driver, named
    two_workers_then_resume(tmp_path, plas_env, postgres_url)


@pytest.mark.slow
def test_two_workers_on_one_sqlite_study_with_a_failing_trial_and_resume(tmp_path, plas_env):
    two_workers_then_resume(tmp_path, plas_env, f"sqlite:///{tmp_path / 'shared.db'}")
