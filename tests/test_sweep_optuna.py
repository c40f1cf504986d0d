"""The Optuna sweeper (`hydra/sweeper=plas_optuna`): the search space from Hydra's syntax, the job-side hook
that reports evaluations and prunes, and real searches on SQLite: pruning, a failing trial, resume."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import optuna
import pytest
from conftest import PLAS, search_args, write_d4rl_file
from omegaconf import OmegaConf
from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution
from optuna.trial import TrialState

from plas.config import compose, sweep_digest
from plas.sweeps.search import (
    CONFIGURATION_ATTR,
    ERROR_ATTR,
    IDENTITY_ATTRS,
    SWEEPER_TARGET,
    SearchError,
    make_pruner,
    make_sampler,
    make_storage,
    search_space,
    trial_hook,
)
from plas.train.loop import Pruned


def test_search_space_from_hydra_sweep_syntax():
    space, fixed = search_space(
        {"policy.max_latent_action": "interval(0.25, 3.0)", "policy.actor_lr": "1e-4"},
        [
            "policy.critic_lr=tag(log, interval(1e-5, 1e-2))",
            "seed=3",
            "policy.batch_size=range(64, 257, 64)",
            "perturbation=eps0,eps0.05",
        ],
    )
    assert space["policy.max_latent_action"] == FloatDistribution(0.25, 3.0)
    assert space["policy.critic_lr"] == FloatDistribution(1e-5, 1e-2, log=True)
    assert space["policy.batch_size"] == CategoricalDistribution([64, 128, 192, 256])
    assert space["perturbation"] == CategoricalDistribution(["eps0", "eps0.05"])
    assert fixed == ["policy.actor_lr=1e-4", "seed=3"]
    # the command line wins over the config's params for the same key
    space, _ = search_space({"policy.max_latent_action": "interval(0.25, 3.0)"},
                            ["policy.max_latent_action=choice(0.5,1,2,3)"])
    assert space == {"policy.max_latent_action": CategoricalDistribution([0.5, 1, 2, 3])}
    assert search_space({}, ["cvae.steps=tag(int, interval(10, 20))"])[0]["cvae.steps"] == IntDistribution(
        10, 20
    )
    with pytest.raises(SearchError, match="nothing to search"):
        search_space({}, ["seed=0"])


def test_pruners_and_samplers_are_optunas_own():
    p = make_pruner({"name": "median", "n_startup_trials": 2, "n_warmup_steps": 1, "interval_steps": 1})
    assert isinstance(p, optuna.pruners.MedianPruner)
    assert isinstance(make_pruner({"name": "hyperband", "min_resource": 1, "max_resource": "auto",
                                   "reduction_factor": 3}), optuna.pruners.HyperbandPruner)
    with pytest.raises(SearchError, match="hydra.sweeper.pruner.name"):
        make_pruner({"name": "nonsense"})
    grid = make_sampler({"name": "grid", "seed": 0}, {"m": CategoricalDistribution([0.5, 1.0])})
    assert isinstance(grid, optuna.samplers.GridSampler)
    with pytest.raises(SearchError, match="grid sampler needs discrete"):
        make_sampler({"name": "grid", "seed": 0}, {"m": FloatDistribution(0.1, 1.0)})


def test_the_job_hook_reports_and_a_median_pruner_stops_a_worse_trial(tmp_path):
    url = f"sqlite:///{tmp_path / 'optuna.db'}"
    pruner = {"name": "median", "n_startup_trials": 1, "n_warmup_steps": 0, "interval_steps": 1}
    study = optuna.create_study(study_name="s", storage=make_storage(url), direction="maximize",
                                pruner=make_pruner(pruner))
    first = study.ask()
    for i, v in enumerate([10.0, 12.0, 14.0], 1):
        first.report(v, i)
    study.tell(first, 14.0)

    def hc(trial):
        return OmegaConf.create({"sweeper": {"_target_": SWEEPER_TARGET, "trial_id": trial._trial_id,
                                             "storage": url, "study_name": "s", "pruner": pruner,
                                             "objective": "final_normalized_score"}})

    good, bad = study.ask(), study.ask()
    report_good, report_bad = trial_hook(hc(good)), trial_hook(hc(bad))
    report_good(5000, {"normalized_score": 11.0}, 1)  # above the median at evaluation 1: goes on
    with pytest.raises(Pruned, match="MedianPruner after evaluation 1"):
        report_bad(5000, {"normalized_score": 3.0}, 1)
    assert study.trials[1].intermediate_values == {1: 11.0}
    assert study.trials[2].intermediate_values == {1: 3.0}
    assert trial_hook(OmegaConf.create({"sweeper": {"_target_": "other", "trial_id": None}})) is None


def search_cmd(tmp_path: Path, *extra: str) -> list[str]:
    data = tmp_path / "data" / "hopper.hdf5"
    if not data.is_file():
        write_d4rl_file(data)
    return [*PLAS, *search_args(data, f"hydra.sweep.dir={tmp_path / 'search'}", *extra)]


def load(tmp_path: Path) -> optuna.Study:
    """The search's study: the one in its SQLite file (its name ends with the settings digest)."""
    storage = f"sqlite:///{tmp_path / 'search' / 'optuna.db'}"
    [name] = optuna.get_all_study_names(storage)
    return optuna.load_study(study_name=name, storage=storage)


def search_identity(tmp_path: Path) -> tuple[str, dict]:
    """The study name and recorded identity that `search_cmd`'s search has, resolved as the sweeper does."""
    overrides = [o for o in search_cmd(tmp_path)[len(PLAS) + 1:] if not o.startswith("hydra.")]
    name = str(compose(overrides, return_hydra_config=True).hydra.sweeper.study_name)
    digest = sweep_digest({"policy.max_latent_action": "interval(0.25, 3.0)"}, overrides)
    return name, {IDENTITY_ATTRS[0]: digest, IDENTITY_ATTRS[1]: "final_normalized_score"}


def prune_and_fail(
    tmp_path: Path, plas_env: dict
) -> tuple[list[str], optuna.Study, optuna.trial.FrozenTrial]:
    # Grid over two values: 0.5 runs and is pruned at its first evaluation (threshold far above any score,
    # judged from evaluation 1 on: no warm-up); -1.0 is an invalid setting: that trial fails, and the search
    # goes on.
    cmd = search_cmd(tmp_path, "hydra/sweeper/sampler=grid", "policy.max_latent_action=choice(0.5,-1.0)",
                     "hydra/sweeper/pruner=threshold", "hydra.sweeper.pruner.lower=1e6",
                     "hydra.sweeper.pruner.n_warmup_steps=1", "hydra.sweeper.n_trials=2")
    r = subprocess.run(cmd, env=plas_env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    study = load(tmp_path)
    by_value = {t.params["policy.max_latent_action"]: t for t in study.trials}
    assert set(by_value) == {0.5, -1.0}
    pruned, failed = by_value[0.5], by_value[-1.0]
    assert pruned.state == TrialState.PRUNED and list(pruned.intermediate_values) == [1]
    assert failed.state == TrialState.FAIL and "policy.max_latent_action" in failed.user_attrs[ERROR_ATTR]
    run = json.loads((tmp_path / "search" / f"trial-{pruned.number:04d}" / "summary.json").read_text())
    assert run["status"] == "pruned" and run["policy_steps_done"] == 25 < run["policy_steps"] == 50
    assert "ThresholdPruner" in run["error"]
    trials_csv = (tmp_path / "search" / "trials.csv").read_text()
    assert "PRUNED" in trials_csv and "FAIL" in trials_csv
    assert "2 jobs: 1 failed, 1 pruned" in (tmp_path / "search" / "summary.md").read_text()
    return cmd, study, pruned


# Slow: the job hook's pruning is tested in-process below; tests/test_faults_search.py keeps a real search in
# the default run
@pytest.mark.slow
def test_sqlite_search_really_prunes_and_records_a_failed_trial_and_goes_on(tmp_path, plas_env):
    _, study, _ = prune_and_fail(tmp_path, plas_env)
    name, identity = search_identity(tmp_path)
    assert study.study_name == name and study.user_attrs == identity
    # pruned: its run; refused: none
    assert {t.user_attrs.get(CONFIGURATION_ATTR) is not None for t in study.trials} == {True, False}
    # A search with other settings under the same study name (here given explicitly) is refused in one line
    # naming both digests, and adds no trial.
    r = subprocess.run(
        search_cmd(tmp_path, "policy.steps=40", f"hydra.sweeper.study_name={name}"),
        env=plas_env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode != 0 and f"plas_settings_digest {identity[IDENTITY_ATTRS[0]]}" in r.stderr, r.stderr[
        -3000:
    ]
    assert "its trials are not added to that study" in r.stderr and len(load(tmp_path).trials) == 2


@pytest.mark.slow
def test_sqlite_search_resumes_and_refuses_a_changed_space(tmp_path, plas_env):
    cmd, study, pruned = prune_and_fail(tmp_path, plas_env)
    # Re-running the same command continues the study: nothing is re-run, and the used-up grid adds nothing.
    first_summary = (tmp_path / "search" / f"trial-{pruned.number:04d}" / "summary.json").read_text()
    r2 = subprocess.run([*cmd[:-1], "hydra.sweeper.n_trials=3"], env=plas_env, capture_output=True, text=True,
                        timeout=600)
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert "2 trials so far, target 3" in r2.stdout and "every grid point has been tried" in r2.stdout
    assert [(t.number, t.state) for t in load(tmp_path).trials] == [(t.number, t.state) for t in study.trials]
    assert (tmp_path / "search" / f"trial-{pruned.number:04d}" / "summary.json").read_text() == first_summary
    # A different search space cannot continue this study: one clear line, no trial started.
    r3 = subprocess.run(search_cmd(tmp_path, "hydra.sweeper.n_trials=3"), env=plas_env, capture_output=True,
                        text=True, timeout=600)
    assert r3.returncode != 0 and "keep the search space to continue the study" in r3.stderr
    assert len(load(tmp_path).trials) == 2
    # Other settings are another study (its name carries their digest), which this directory's trials are not.
    r4 = subprocess.run(search_cmd(tmp_path, "policy.steps=40", "hydra.sweeper.n_trials=3"), env=plas_env,
                        capture_output=True, text=True, timeout=600)
    assert r4.returncode != 0 and "give it its own hydra.sweep.dir" in r4.stderr, r4.stderr[-3000:]
    assert len(load(tmp_path).trials) == 2


@pytest.mark.slow
def test_a_dead_workers_trial_goes_stale_and_is_rerun_in_its_own_directory(tmp_path, plas_env):
    (tmp_path / "search").mkdir()
    url = f"sqlite:///{tmp_path / 'search' / 'optuna.db'}"
    name, identity = search_identity(tmp_path)
    study = optuna.create_study(
        study_name=name,
        direction="maximize",
        storage=make_storage(url, heartbeat_interval=1, grace_period=2, max_retries=2),
    )
    for k, v in identity.items():  # as the worker recorded it when it created the study
        study.set_user_attr(k, v)
    dead = study.ask()  # a worker asked this trial, heartbeat once, then died
    value = dead.suggest_float("policy.max_latent_action", 0.25, 3.0)
    study._storage.record_heartbeat(dead._trial_id)
    cmd = search_cmd(tmp_path, "hydra.sweeper.heartbeat_interval=1", "hydra.sweeper.grace_period=2",
                     "hydra.sweeper.n_trials=1", "hydra/sweeper/pruner=none")
    r = subprocess.run(cmd, env=plas_env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    trials = load(tmp_path).trials
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.COMPLETE]
    # failed by the heartbeat check, so it did not use the budget
    assert ERROR_ATTR not in trials[0].user_attrs
    assert trials[1].params["policy.max_latent_action"] == value  # the same trial again ...
    # ... in its directory
    run = json.loads((tmp_path / "search" / "trial-0000" / "summary.json").read_text())
    assert run["status"] == "completed" and run["max_latent_action"] == pytest.approx(value)
    assert not (tmp_path / "search" / "trial-0001").exists()
    # trials.csv names each trial's directory: the re-run's is the original's (which, asked here by hand and
    # not by a sweeper, recorded none)
    assert [
        line.split(",")[:2] for line in (tmp_path / "search" / "trials.csv").read_text().splitlines()
    ] == [["number", "dir"], ["0", ""], ["1", "trial-0000"]]


@pytest.mark.slow
def test_trials_run_in_parallel_through_the_joblib_launcher(tmp_path, plas_env):
    cmd = search_cmd(tmp_path, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "hydra.sweeper.n_jobs=2",
                     "hydra.sweeper.n_trials=2", "hydra/sweeper/pruner=none", "hydra.sweeper.sampler.seed=0")
    r = subprocess.run(cmd, env=plas_env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "is launching 2 jobs" in r.stderr + r.stdout  # one joblib batch of two trials
    trials = load(tmp_path).trials
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 2
    assert all(len(t.intermediate_values) == 2 for t in trials)  # reported from the joblib workers


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def get_json(url: str):
    with urllib.request.urlopen(url, timeout=10) as response:
        return json.loads(response.read())


@pytest.mark.slow  # a real search, then the dashboard's server
def test_optuna_dashboard_serves_a_real_searchs_study_on_loopback(tmp_path, plas_env):
    dashboard = shutil.which("optuna-dashboard", path=str(Path(sys.executable).parent))
    if dashboard is None:
        if os.environ.get("PLAS_REQUIRE_EXTRAS") == "1":
            pytest.fail("optuna-dashboard is not installed but PLAS_REQUIRE_EXTRAS=1 (the sweeps extra)")
        pytest.skip("optuna-dashboard is not installed (the sweeps extra: pip install -e '.[sweeps]')")
    # A grid over eval.every: 25 evaluates twice and is pruned at its second evaluation (a threshold no score
    # reaches, after 2 warm-up evaluations); 50 evaluates once, inside the warm-up, and completes with its
    # score.
    cmd = search_cmd(
        tmp_path,
        "hydra/sweeper/sampler=grid",
        "policy.max_latent_action=1.0",
        "eval.every=choice(25,50)",
        "hydra/sweeper/pruner=threshold",
        "hydra.sweeper.pruner.lower=1e6",
        "hydra.sweeper.pruner.n_warmup_steps=2",
        "hydra.sweeper.n_trials=2",
    )
    r = subprocess.run(cmd, env=plas_env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    study = load(tmp_path)
    port = free_port()
    server = subprocess.Popen(
        [
            dashboard,
            f"sqlite:///{tmp_path / 'search' / 'optuna.db'}",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--quiet",
        ],
        env=plas_env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 180
        while True:  # until it listens (imports take a while on a loaded machine)
            assert server.poll() is None, server.stderr.read()[-3000:]
            try:
                studies = get_json(f"{base}/api/studies")["study_summaries"]
                break
            except OSError:
                assert time.monotonic() < deadline, "optuna-dashboard did not answer within 180 s"
                time.sleep(0.5)
        (summary,) = studies
        assert summary["study_name"] == study.study_name and summary["directions"] == ["maximize"]
        detail = get_json(f"{base}/api/studies/{summary['study_id']}")
        trials = {t["params"][0]["param_external_value"]: t for t in detail["trials"]}
        assert {every: t["state"] for every, t in trials.items()} == {"25": "Pruned", "50": "Complete"}
        by_number = {t.number: t for t in study.trials}
        done, pruned = trials["50"], trials["25"]
        assert done["values"] == [pytest.approx(by_number[done["number"]].value)]
        assert [v["step"] for v in pruned["intermediate_values"]] == [1, 2]
        assert [v["value"] for v in pruned["intermediate_values"]] == [
            pytest.approx(v) for v in by_number[pruned["number"]].intermediate_values.values()]
        assert [t["number"] for t in detail["best_trials"]] == [done["number"]]
        with urllib.request.urlopen(f"{base}/dashboard", timeout=10) as page:  # the UI itself
            assert page.status == 200 and b"<html" in page.read().lower()
    finally:
        server.terminate()
        server.wait(timeout=30)
