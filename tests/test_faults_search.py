"""Issue 14, class 8 (sweeps and searches): a storage URL whose driver is missing, a seeded search continued,
the default pruners' warm-up, an Optuna search stopped by SIGINT / SIGTERM for real and continued, and the
trial directories in trials.csv. The search loop itself (plas.sweeps.search.Search) runs here with a stand-in
launcher whose trials end at once; the signals go to the real `plas -m` command."""

from __future__ import annotations

import csv
import signal
import socket
import time
from pathlib import Path
from types import SimpleNamespace

import optuna
import pytest
import sqlalchemy.exc
from conftest import PLAS, search_args, write_d4rl_file
from fault_helpers import Job, assert_no_traceback, fault_env, log_rows, resume_command, summary
from hydra.core.utils import JobReturn, JobStatus
from omegaconf import OmegaConf
from optuna.trial import TrialState

from hydra_plugins.plas_optuna_sweeper.optuna_sweeper import WARMUP_EVALS
from plas.cli.sweep import main as sweep_command
from plas.cli.train import main as train_main
from plas.config import compose
from plas.sweeps.search import (
    DIR_ATTR,
    ERROR_ATTR,
    INTERRUPTED_ATTR,
    Search,
    SearchError,
    check_driver,
    counts_towards_budget,
    make_pruner,
    make_storage,
)
from plas.train.interrupt import Interrupted

MLA = "policy.max_latent_action"


# ---- drivers -------------------------------------------------------------------------------------------
def test_a_storage_url_whose_driver_is_missing_names_the_setting_and_the_pip_package():
    check_driver("postgresql://plas@127.0.0.1:5432/optuna")  # psycopg (3): what plain postgresql:// loads
    check_driver("postgresql+psycopg2://plas@127.0.0.1:5432/optuna")
    with pytest.raises(SearchError) as e:
        check_driver("postgresql+pg8000://plas:s3cret@127.0.0.1:5432/optuna")
    assert str(e.value) == (
        "setting 'hydra.sweeper.storage' (postgresql+pg8000://plas:***@127.0.0.1:5432/optuna): "
        "its driver 'pg8000' (module 'pg8000') is not installed: pip install 'pg8000'"
    )
    with pytest.raises(SearchError, match="its driver 'pymysql' .* pip install 'PyMySQL'"):
        make_storage("mysql+pymysql://plas@127.0.0.1:1/optuna")  # (a trial's side)
    with pytest.raises(SearchError, match="SQLAlchemy knows no database 'postgres'"):
        check_driver("postgres://plas@h/optuna")


def test_the_command_refuses_a_missing_driver_in_one_line_with_exit_2_and_writes_nothing(tmp_path, plas_env,
                                                                                         command):
    """plas's main() in-process, as the console script calls it."""
    sweep = tmp_path / "search"
    done = command(train_main, "-m", "+sweep=optuna-mla", "experiment=debug", f"hydra.sweep.dir={sweep}",
                   "hydra.sweeper.storage=mysql+pymysql://plas:pw@127.0.0.1:1/optuna",
                   env={k: plas_env[k] for k in ("PLAS_CVAE_CACHE", "PLAS_DATA_DIR")})
    assert done.code == 2, done.err[-3000:]
    assert done.err_lines == [
        "plas: error: setting 'hydra.sweeper.storage' (mysql+pymysql://plas:***@127.0.0.1:1/optuna): "
        "its driver 'pymysql' (module 'pymysql') is not installed: pip install 'PyMySQL'"
    ]
    assert not sweep.exists()


# ---- the search loop with a stand-in launcher -----------------------------------------------------------
class Launcher:
    """Each trial's job ends at once, its score from its max latent action; `interrupt` says which launches
    (0, 1, ...) are stopped instead: raised in the sweeper's process ('raise') or returned by the job
    ('return')."""

    def __init__(self, interrupt: dict[int, str] | None = None):
        self.interrupt, self.launches, self.jobs = interrupt or {}, 0, []

    def launch(self, batch, initial_job_idx):
        how = self.interrupt.get(self.launches)
        self.launches += 1
        returns = []
        for overrides in batch:
            job = dict(o.split("=", 1) for o in overrides)
            self.jobs.append(job)
            if how == "raise":
                e = Interrupted(signal.SIGINT)
                e.phase, e.step, e.resume_step = "policy", 30, 30
                raise e
            if how == "return":
                returns.append(JobReturn(status=JobStatus.FAILED, _return_value=Interrupted(signal.SIGTERM)))
                continue
            score = -(float(job[MLA]) - 1.0) ** 2
            returns.append(JobReturn(status=JobStatus.COMPLETED,
                                     _return_value={"status": "completed", "final_normalized_score": score}))
        return returns


def sweeper(root: Path, launcher: Launcher, **settings) -> SimpleNamespace:
    """What the plugin hands the search loop: its settings (as Hydra instantiates them) and the sweep's
    config."""
    values = {
        "study_name": "s",
        "storage": None,
        "direction": "maximize",
        "objective": "final_normalized_score",
        "n_trials": 3,
        "n_jobs": 1,
        "params": {MLA: "interval(0.25, 3.0)"},
        "sampler": {"name": "random", "seed": 0},
        "pruner": {"name": "nop"},
        "heartbeat_interval": None,
        "grace_period": None,
        "max_retries": 2,
        **settings,
    }
    values = {k: OmegaConf.create(v) if isinstance(v, dict) else v for k, v in values.items()}
    config = OmegaConf.create({"hydra": {"sweep": {"dir": str(root)}, "job": {"config_name": "config"},
                                         "overrides": {"hydra": []}}})
    return SimpleNamespace(**values, config=config, launcher=launcher)


@pytest.fixture
def fast_identity(monkeypatch):
    """The study's settings digest without composing the config for each search (tests/test_sweep_identity.py
    checks the real one)."""
    monkeypatch.setattr("plas.sweeps.search.sweep_digest", lambda *args: "0123456789abcdef")


def search(root: Path, launcher: Launcher | None = None, **settings) -> Launcher:
    launcher = launcher or Launcher()
    Search(sweeper(root, launcher, **settings), []).run()
    return launcher


def load(root: Path) -> optuna.Study:
    return optuna.load_study(study_name="s", storage=f"sqlite:///{root / 'optuna.db'}")


def trials_csv(root: Path) -> list[dict]:
    with open(root / "trials.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize(
    "sampler",
    [{"name": "random", "seed": 0}, {"name": "tpe", "seed": 0, "n_startup_trials": 10}],
    ids=["random", "tpe"],
)
def test_a_seeded_search_continued_draws_new_values_and_the_same_command_the_same_ones(
    tmp_path, sampler, fast_identity
):
    def three_then_six(root: Path) -> list[float]:
        for n in (3, 6):  # the same command twice, the second with a larger budget
            search(root, n_trials=n, sampler=sampler)
        return [t.params[MLA] for t in load(root).trials]

    values = three_then_six(tmp_path / "a")
    assert len(set(values)) == 6  # (with the seed alone, the second command drew the first three again)
    assert three_then_six(tmp_path / "b") == values  # deterministic for the same study state
    search(tmp_path / "c", n_trials=6, sampler=sampler)  # the seed follows the study, not the command
    assert [t.params[MLA] for t in load(tmp_path / "c").trials] == values
    search(tmp_path / "d", n_trials=3, sampler={**sampler, "seed": None})  # no seed: random
    assert [t.params[MLA] for t in load(tmp_path / "d").trials] != values[:3]


def test_an_interrupted_trial_is_requeued_and_run_again_in_its_directory(tmp_path, fast_identity):
    root = tmp_path / "search"
    with pytest.raises(Interrupted) as e:
        search(root, Launcher({0: "raise"}), n_trials=2)
    assert e.value.note == "trial 0 re-queued as trial 1 (it resumes in trial-0000)"
    assert (e.value.run_dir, e.value.dir_key) == (root, "hydra.sweep.dir")  # (set by the job for a real one)
    interrupted, queued = load(root).trials
    assert interrupted.state == TrialState.FAIL and not counts_towards_budget(interrupted)
    assert (
        interrupted.user_attrs[INTERRUPTED_ATTR]
        == "interrupted by SIGINT after policy step 30 (checkpointed)"
    )
    assert queued.state == TrialState.WAITING and queued.params == interrupted.params
    assert [(r["number"], r["dir"], r["state"]) for r in trials_csv(root)] == [
        ("0", "trial-0000", "FAIL"),
        ("1", "trial-0000", "WAITING"),
    ]
    # the same command again: the queued trial runs first, in trial-0000 (it resumes its checkpoint there)
    launcher = search(root, n_trials=2)
    assert launcher.jobs[0]["hydra.sweep.subdir"] == "trial-0000" and float(launcher.jobs[0][MLA]) == \
        interrupted.params[MLA]
    trials = load(root).trials
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.COMPLETE, TrialState.COMPLETE]
    assert INTERRUPTED_ATTR not in trials[1].user_attrs and trials[1].user_attrs[DIR_ATTR] == str(
        root / "trial-0000"
    )
    assert [r["dir"] for r in trials_csv(root)] == ["trial-0000", "trial-0000", "trial-0002"]


def test_a_job_that_comes_back_interrupted_is_run_again_up_to_max_retries(tmp_path, fast_identity):
    root = tmp_path / "search"
    search(root, Launcher({0: "return"}), n_trials=1)  # the sweeper goes on: the re-queued trial runs next
    first, again = load(root).trials
    assert first.state == TrialState.FAIL and first.user_attrs[INTERRUPTED_ATTR] == "interrupted (SIGTERM)"
    assert again.state == TrialState.COMPLETE and again.params == first.params
    assert [r["dir"] for r in trials_csv(root)] == ["trial-0000", "trial-0000"]
    # always interrupted: after max_retries re-runs it counts as a failed trial (the search ends)
    root = tmp_path / "always"
    search(root, Launcher({0: "return", 1: "return"}), n_trials=1, max_retries=1)
    assert [(t.state, ERROR_ATTR in t.user_attrs) for t in load(root).trials] == [(TrialState.FAIL, False),
                                                                                 (TrialState.FAIL, True)]


def damage_db(root: Path, how: str) -> None:
    root.mkdir(parents=True)
    db = root / "optuna.db"
    if how == "garbage":
        db.write_bytes(bytes(range(256)) * 20)
    elif how == "directory":
        db.mkdir()
    else:  # a real study, cut in half
        search(tmp := root.parent / "whole", n_trials=1)
        whole = (tmp / "optuna.db").read_bytes()
        db.write_bytes(whole[:len(whole) // 2])


@pytest.mark.parametrize("how", ["garbage", "directory", "truncated"])
def test_an_optuna_db_that_is_garbage_truncated_or_a_directory_is_one_line_at_once(
    tmp_path, how, fast_identity
):
    root = tmp_path / "search"
    damage_db(root, how)
    start = time.monotonic()
    with pytest.raises(SearchError) as e:
        search(root, n_trials=1)
    assert time.monotonic() - start < 5  # (no retries: the file stays what it is)
    line = str(e.value)
    assert (
        line.startswith(
            f"setting 'hydra.sweeper.storage' (sqlite:///{root / 'optuna.db'}): cannot use the "
            "study's database: "
        )
        and "\n" not in line
    ), line


def test_two_sweepers_starting_together_on_a_fresh_sqlite_study_retry_the_table_race(tmp_path, monkeypatch):
    """The loser of the race to create Optuna's tables (UNIQUE constraint failed: alembic_version) tries
    again."""
    real, calls = optuna.storages.RDBStorage, []

    def racing(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise sqlalchemy.exc.IntegrityError("INSERT INTO alembic_version", {}, Exception(
                "UNIQUE constraint failed: alembic_version.version_num"))
        return real(*args, **kwargs)

    monkeypatch.setattr(optuna.storages, "RDBStorage", racing)
    monkeypatch.setattr("plas.sweeps.search.time.sleep", lambda s: None)
    make_storage(f"sqlite:///{tmp_path / 'optuna.db'}")
    assert len(calls) == 2


@pytest.mark.parametrize("sweep", ["interval(3, 1)", "choice()", "range(3, 1)", "tag(log, interval(0, 1))"])
def test_a_search_parameter_that_holds_no_value_is_one_line_naming_it(tmp_path, sweep, fast_identity):
    with pytest.raises(SearchError) as e:
        search(tmp_path / "search", params={MLA: sweep})
    assert str(e.value).startswith(f"search parameter '{MLA}': '{MLA}={sweep}' holds no value to search ("), (
        e.value
    )
    assert not (tmp_path / "search").exists()


@pytest.mark.slow  # about 12 s: six tries of one second each
def test_a_postgresql_server_that_never_answers_is_one_line_after_the_connect_timeout(monkeypatch):
    monkeypatch.setattr("plas.sweeps.search.CONNECT_TIMEOUT", 1)
    with socket.create_server(("127.0.0.1", 0)) as server:  # accepts connections, never says a word
        port = server.getsockname()[1]
        start = time.monotonic()
        with pytest.raises(SearchError, match="cannot use the study's database: .*timeout"):
            make_storage(f"postgresql://plas@127.0.0.1:{port}/optuna")
    assert time.monotonic() - start < 30


# ---- pruner warm-up -------------------------------------------------------------------------------------
def composed_pruner(name: str) -> dict:
    hc = compose(["+sweep=optuna-mla", f"hydra/sweeper/pruner={name}"], return_hydra_config=True).hydra
    return OmegaConf.to_container(hc.sweeper.pruner, resolve=True)


def first_pruned_evaluation(node: dict) -> int | None:
    """A study of 6 good completed trials (100 at every evaluation, as the job reports them), then one that
    scores 0 at every evaluation: the evaluation at which the pruner stops it. The study has a fixed name:
    Hyperband puts each trial in a bracket by a hash of the study's name and the trial's number, and an
    unnamed study's name is random (in about 1 of 13 names, the bad trial's bracket judges no evaluation of
    the 20)."""
    study = optuna.create_study(study_name="first-pruned-evaluation", direction="maximize",
                                pruner=make_pruner(node))
    for _ in range(6):
        trial = study.ask()
        for index in range(1, 21):
            trial.report(100.0, index)
            assert not trial.should_prune()
        study.tell(trial, 100.0)
    bad = study.ask()
    for index in range(1, 21):
        bad.report(0.0, index)
        if bad.should_prune():
            return index
    return None


def test_the_default_pruners_judge_no_trial_before_its_warm_up_evaluations():
    median = composed_pruner("median")  # the default, as `plas -m +sweep=optuna-mla` composes it
    assert median == {
        "name": "median",
        "n_startup_trials": 5,
        "n_warmup_steps": WARMUP_EVALS,
        "interval_steps": 1,
    }
    assert compose(["+sweep=optuna-mla"], return_hydra_config=True).hydra.sweeper.pruner.name == "median"
    assert WARMUP_EVALS == 5
    for name in ("median", "percentile", "threshold", "hyperband", "successive_halving"):
        node = composed_pruner(name)
        if name == "threshold":
            node["lower"] = 50.0
        first = first_pruned_evaluation(node)
        # never before the warm-up; the pruners that judge each evaluation stop it right after
        assert first is not None and first >= WARMUP_EVALS, (name, first)
        if name in ("median", "percentile", "threshold"):
            assert first == WARMUP_EVALS, (name, first)


# ---- a real search stopped by a signal -------------------------------------------------------------------
# (about 25 s on the shared 2-core machine: SIGINT in the default run, SIGTERM marked slow; the re-queue logic
# itself is tested fast above)
@pytest.mark.parametrize("sig", [signal.SIGINT, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)],
                         ids=["SIGINT", "SIGTERM"])
def test_a_search_stopped_by_a_signal_requeues_its_trial_and_resumes_it(tmp_path, plas_env, sig):
    data = write_d4rl_file(tmp_path / "data" / "hopper.hdf5", n=300)
    sweep = tmp_path / "search"
    args = [
        *search_args(data),
        "cvae.steps=100",
        "policy.steps=600",
        "eval.every=200",
        "log.every=10",
        "checkpoint.every=200",
        "hydra/sweeper/pruner=none",
        "hydra.sweeper.n_trials=1",
        "hydra.sweeper.sampler.seed=0",
        f"hydra.sweep.dir={sweep}",
    ]
    env = fault_env(plas_env)
    job = Job(args, env, tmp_path / "out1")
    run_dir = sweep / "trial-0000"
    job.wait_for_step(run_dir, "policy", 250)  # its first evaluation (step 200) reported and checkpointed
    assert job.kill(sig) == 128 + sig
    assert_no_traceback(job)
    last = job.stderr.strip().splitlines()[-1]
    assert last.startswith(f"plas: interrupted by {signal.Signals(sig).name} after policy step "), job.stderr[
        -3000:
    ]
    assert (
        "; trial 0 re-queued as trial 1 (it resumes in trial-0000); to resume, run the same command: " in last
    )
    assert summary(run_dir)["status"] == "interrupted"
    storage = f"sqlite:///{sweep / 'optuna.db'}"
    [name] = optuna.get_all_study_names(storage)
    interrupted, queued = optuna.load_study(study_name=name, storage=storage).trials
    assert interrupted.state == TrialState.FAIL and interrupted.user_attrs[INTERRUPTED_ATTR].startswith(
        f"interrupted by {signal.Signals(sig).name} after policy step ")
    assert queued.state == TrialState.WAITING and queued.params == interrupted.params
    assert [(r["dir"], r["state"]) for r in trials_csv(sweep)] == [
        ("trial-0000", "FAIL"),
        ("trial-0000", "WAITING"),
    ]

    again = Job(resume_command(job.stderr)[len(PLAS):], env, tmp_path / "out2")
    assert again.wait() == 0, again.stderr[-3000:]
    assert_no_traceback(again)
    trials = optuna.load_study(study_name=name, storage=storage).trials
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.COMPLETE]
    assert list(trials[1].intermediate_values) == [1, 2, 3]  # the first evaluation kept, not run again
    run = summary(run_dir)
    assert run["status"] == "completed" and run["policy_steps_done"] == 600
    keys = [(r["phase"], r["step"]) for r in log_rows(run_dir)]
    assert len(keys) == len(set(keys)) and ("policy", 600) in keys  # resumed: no step trained twice
    assert "resum" in (run_dir / "console.log").read_text().lower()
    assert not (sweep / "trial-0001").exists()
    assert [(r["dir"], r["state"]) for r in trials_csv(sweep)] == [
        ("trial-0000", "FAIL"),
        ("trial-0000", "COMPLETE"),
    ]


# ---- plas-sweep with odd arguments ------------------------------------------------------------------------
@pytest.mark.parametrize(
    "argv, line",
    [
        (["list", "nosuch"], "plas-sweep: error: In 'config': Could not find 'sweep/nosuch'"),
        (["list", "figure6", "nokey=1"], "plas-sweep: error: unknown setting 'nokey'"),
        (["list", "figure6", "dataset=nope"], "plas-sweep: error: unknown dataset 'nope'"),
        (["batched", "nosuch"], "plas-sweep: error: In 'config': Could not find 'sweep/nosuch'"),
        (["batched", "figure6", "dataset=="], "plas-sweep: error: cannot parse override 'dataset=='"),
        (["cost", "figure6", "seed=x=y"], "plas-sweep: error: cannot parse override 'seed=x=y'"),
    ],
    ids=[
        "unknown-sweep",
        "unknown-key",
        "unknown-option",
        "batched-unknown-sweep",
        "bad-syntax",
        "cost-bad-syntax",
    ],
)
def test_plas_sweep_refuses_an_unknown_sweep_key_or_option_in_one_line_before_printing(argv, line, capsys):
    with pytest.raises(SystemExit) as e:
        sweep_command(argv)
    out, err = capsys.readouterr()
    assert e.value.code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith(line), err
