"""Sweeps on a real one-node Slurm (tests/slurm_cluster.py) through Hydra's submitit launcher and the `slurm`
preset, as the README tells a researcher to run them: a grid sweep equals the same sweep through the basic
launcher; a job re-queued by Slurm (`scontrol requeue`, as a pre-emption does) or warned before its time limit
stops at the end of the step in progress, checkpoints it, runs again and ends with the rows of an
uninterrupted run, none twice; `scancel` leaves the run `interrupted` with the command that resumes it; a
failing job is reported and the others complete; parallel jobs on the cluster share one CVAE; an Optuna
search's pre-empted trial resumes; no password reaches a file of the cluster's.

Every wait is on a state (sacct, squeue, a file), with generous limits: the machine may be small and loaded.
A re-queued job is held by Slurm for two minutes (its BeginTime); the tests release it with `scontrol update
StartTime=now`, as an administrator may."""

from __future__ import annotations

import csv
import json
import re
import subprocess
import time
from pathlib import Path

import pytest
from conftest import PLAS, search_args, write_d4rl_file

from plas.files import read_json

# the two datasets' D4RL files, made by the tests in D4RL's layout: (env, obs_dim, act_dim)
D4RL = {"hopper-medium": ("hopper_medium-v2.hdf5", 11, 3),
        "walker2d-medium": ("walker2d_medium-v2.hdf5", 17, 6)}
# what a run's summary.json holds that must be equal between two runs of the same settings (not when or where
# it ran)
SAME = ("status", "dataset", "seed", "max_latent_action", "settings_digest", "data_fingerprint", "cvae_key",
        "final_return", "final_normalized_score", "last_k_return", "last_k_normalized_score",
        "policy_steps_done", "error")


@pytest.fixture
def slurm_env(slurm_cluster, plas_env, tmp_path):
    """plas_env, with the cluster's SLURM_CONF and D4RL's folder holding the tests' two files."""
    folder = tmp_path / "d4rl"
    for i, (name, obs, act) in enumerate(D4RL.values()):
        write_d4rl_file(folder / name, n=300, obs_dim=obs, act_dim=act, seed=i)
    return {**plas_env, **slurm_cluster.env, "D4RL_DATASET_DIR": str(folder)}


def sweep_cmd(sweep: Path, *extra: str, launcher: str = "slurm") -> list[str]:
    """`plas -m +sweep=figure6` at debug sizes, one max latent action, through the `slurm` preset (one CPU and
    1 GB a job: the node has two CPUs) or another launcher."""
    launch = (["hydra/launcher=slurm", "hydra.launcher.cpus_per_task=1", "hydra.launcher.mem_gb=1"]
              if launcher == "slurm" else [] if launcher == "basic" else [f"hydra/launcher={launcher}"])
    return [*PLAS, "-m", "+sweep=figure6", "experiment=debug", "eval.episodes=1", "max_latent_action=mla1",
            *launch, f"hydra.sweep.dir={sweep}", *extra]


def run(cmd: list[str], env: dict, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def start(cmd: list[str], env: dict, out: Path) -> subprocess.Popen:
    """The sweep's launching process, in the background (its output in `out`.out / .err)."""
    return subprocess.Popen(cmd, env=env, stdout=open(f"{out}.out", "w"), stderr=open(f"{out}.err", "w"),
                            start_new_session=True)


def ended(proc: subprocess.Popen, out: Path, timeout: float = 900) -> tuple[int, str, str]:
    code = proc.wait(timeout=timeout)
    return code, Path(f"{out}.out").read_text(), Path(f"{out}.err").read_text()


def run_dirs(sweep: Path) -> dict[str, Path]:
    """The sweep's job directories (those with a summary.json), by their path under the sweep."""
    return {p.parent.relative_to(sweep).as_posix(): p.parent for p in sweep.rglob("summary.json")}


def job_ids(sweep: Path) -> list[str]:
    """The Slurm job ids submitit submitted for the sweep (an array's tasks: ID_N), from .submitit/."""
    return sorted(p.name.removesuffix("_submitted.pkl") for p in sweep.glob(".submitit/*/*_submitted.pkl"))


def rows(run_dir: Path) -> tuple[list[dict], list[dict]]:
    """A run's evaluation rows (eval.csv, without the wall clock) and training log rows (train_log.jsonl)."""
    with open(run_dir / "eval.csv") as f:
        evals = [{k: v for k, v in r.items() if k != "wall_seconds"} for r in csv.DictReader(f)]
    log = [json.loads(line) for line in (run_dir / "train_log.jsonl").read_text().splitlines()]
    return evals, log


def report(cluster, *lines: str) -> None:
    """What Slurm did and plas wrote, for the record (pytest -rP shows it): the lines, then the sacct states
    the test saw each job in."""
    for line in lines:
        print(f"[slurm] {line}")
    for jid, states in sorted(cluster.history.items()):
        print(f"[slurm] job {jid}: {' -> '.join(states)}")
    cluster.history.clear()


def lines_with(text: str, *parts: str) -> list[str]:
    return [li.strip() for li in text.splitlines() if any(p in li for p in parts)]


def same(summary: dict) -> dict:
    return {k: summary.get(k) for k in SAME}


def job_log(sweep: Path, job_id: str) -> str:
    """The job's logs under .submitit/, stderr then stdout (all its runs: Slurm appends)."""
    return "".join(p.read_text(errors="replace") for suffix in ("err", "out")
                   for p in sweep.glob(f".submitit/{job_id}/*_log.{suffix}"))


def wait_state(cluster, job_id: str, state: str) -> None:
    """Wait until sacct gives the job this state (submitit has a job's result before its process ends)."""
    cluster.wait_for(lambda: cluster.jobs(job_id).get(job_id) == state, f"job {job_id} to be {state}")


def release_when_held(cluster, job_id: str) -> bool:
    """A re-queued job waits two minutes before it may start (Reason=BeginTime): let it start now."""
    if cluster.squeue().get(job_id) == "PENDING" and cluster.job_field(job_id, "Reason") == "BeginTime":
        cluster.scontrol("update", f"JobId={job_id}", "StartTime=now")
        return True
    return False


def wait_in_policy_phase(cluster, run_dir_of, step: int, timeout: float = 600) -> Path:
    """Wait until a run has logged policy step `step` (its train_log.jsonl), and return its directory."""
    found: list[Path] = []

    def there() -> bool:
        d = run_dir_of()
        if d is None or not (d / "train_log.jsonl").is_file():
            return False
        text = (d / "train_log.jsonl").read_text()
        if f'"phase": "policy", "step": {step},' in text:
            found.append(d)
            return True
        return False

    cluster.wait_for(there, f"a run in its policy phase (step {step})", timeout=timeout)
    return found[0]


def reference(tmp_path: Path, env: dict, *extra: str) -> Path:
    """The same job run without interruption (the basic launcher, its own CVAE cache): its run directory."""
    sweep = tmp_path / "reference"
    r = run(sweep_cmd(sweep, *extra, launcher="basic"),
            {**env, "PLAS_CVAE_CACHE": str(tmp_path / "ref-cache")})
    assert r.returncode == 0, r.stderr[-3000:]
    [d] = run_dirs(sweep).values()
    return d


def test_plas_takes_over_only_submitits_own_warning_handler(monkeypatch):
    import signal

    from plas.sweeps.submitit_job import submitit_warning

    class SignalHandler:  # the name and method submitit's handler has (submitit.core.job_environment)
        def checkpoint_and_try_requeue(self, signum, frame):
            pass

    saved = signal.getsignal(signal.SIGUSR2), signal.getsignal(signal.SIGUSR1)
    try:
        signal.signal(signal.SIGUSR2, SignalHandler().checkpoint_and_try_requeue)
        monkeypatch.delenv("SUBMITIT_EXECUTOR", raising=False)
        assert submitit_warning() is None  # not a submitit job
        monkeypatch.setenv("SUBMITIT_EXECUTOR", "slurm")
        assert submitit_warning() == signal.SIGUSR2
        monkeypatch.setenv("SUBMITIT_PREEMPT_SIGNAL", "USR1")  # submitit's own setting for another signal
        assert submitit_warning() is None  # (its handler is not on SIGUSR1)
        signal.signal(signal.SIGUSR1, SignalHandler().checkpoint_and_try_requeue)
        assert submitit_warning() == signal.SIGUSR1
        monkeypatch.delenv("SUBMITIT_PREEMPT_SIGNAL")
        signal.signal(signal.SIGUSR2, signal.SIG_DFL)  # someone else's handler: left alone
        assert submitit_warning() is None
    finally:
        signal.signal(signal.SIGUSR2, saved[0])
        signal.signal(signal.SIGUSR1, saved[1])


def test_where_slurm_cannot_be_had_the_reason_is_one_line(monkeypatch):
    import slurm_cluster

    monkeypatch.setattr(slurm_cluster.os, "geteuid", lambda: 1000)
    assert slurm_cluster.why_not() == "the one-node Slurm runs its daemons as root, and this is not root"
    monkeypatch.setattr(slurm_cluster.os, "geteuid", lambda: 0)
    missing = ("slurmdbd", "mariadbd")
    monkeypatch.setattr(slurm_cluster.shutil, "which", lambda p, path=None: None if p in missing else p)
    assert slurm_cluster.why_not() == ("Slurm's programs are missing (slurmdbd, mariadbd; apt-get install "
                                       "munge slurmctld slurmd slurmdbd slurm-client mariadb-server)")


# ---- a grid sweep (the default run: two datasets on Slurm; the slow set: two seeds, against basic) --------
def slurm_grid(tmp_path: Path, env: dict, cluster, grid: tuple[str, ...], n: int) -> Path:
    """The grid swept on Slurm: it completes, one array of n jobs, each COMPLETED, no sacct warning; the
    sweep's directory."""
    sweep = tmp_path / "sweep"
    r = run(sweep_cmd(sweep, *grid), env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Bypassing sacct error" not in r.stdout + r.stderr  # the cluster's accounting answers submitit
    ids = job_ids(sweep)
    assert len(ids) == n and len({i.split("_")[0] for i in ids}) == 1  # one array
    for i in ids:
        wait_state(cluster, i, "COMPLETED")
    assert [s["status"] for s in map(read_json, sweep.rglob("summary.json"))] == ["completed"] * n
    report(cluster, f"jobs {ids}", *lines_with(r.stdout + r.stderr, "sacct"))
    return sweep


def test_a_sweep_on_slurm_completes_and_its_directories_read_like_any_other(tmp_path, slurm_env,
                                                                           slurm_cluster, capsys):
    grid = ("dataset=hopper-medium,walker2d-medium", "seed=0")
    sweep = slurm_grid(tmp_path, slurm_env, slurm_cluster, grid, 2)
    # plas-sweep summary and the analysis read the Slurm sweep's directories like any other
    from analysis.runs import sweep_gaps
    from plas.cli.sweep import main as sweep_main

    assert sweep_main(["summary", str(sweep)]) == 0
    assert "2 jobs: 2 completed" in capsys.readouterr().out
    assert "2 jobs: 2 completed" in (sweep / "summary.md").read_text()
    [gap] = sweep_gaps([sweep])
    assert gap.expected == 2 and not gap.missing


@pytest.mark.slow
def test_a_grid_sweep_on_slurm_equals_the_same_sweep_through_the_basic_launcher(tmp_path, slurm_env,
                                                                                 slurm_cluster):
    grid = ("dataset=hopper-medium,walker2d-medium", "seed=0,1")
    sweep = slurm_grid(tmp_path, slurm_env, slurm_cluster, grid, 4)
    basic = tmp_path / "basic"
    r = run(sweep_cmd(basic, *grid, launcher="basic"),
            {**slurm_env, "PLAS_CVAE_CACHE": str(tmp_path / "basic-cache")})
    assert r.returncode == 0, r.stderr[-3000:]
    on_slurm, here = run_dirs(sweep), run_dirs(basic)
    assert sorted(on_slurm) == sorted(here) and len(here) == 4  # the same job directories
    for job, d in on_slurm.items():  # the same configurations, the same numbers
        assert same(read_json(d / "summary.json")) == same(read_json(here[job] / "summary.json")), job
        assert rows(d) == rows(here[job]), job


# ---- pre-emption ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_job_requeued_in_its_policy_phase_checkpoints_that_step_and_resumes_with_the_same_rows(
    tmp_path, slurm_env, slurm_cluster
):
    # checkpoint.every beyond the run: the only checkpoint is the one the signal asks for
    extra = ("dataset=hopper-medium", "seed=0", "policy.steps=6000", "eval.every=500",
             "checkpoint.every=100000")
    sweep = tmp_path / "sweep"
    proc = start(sweep_cmd(sweep, *extra), slurm_env, tmp_path / "launch")
    run_dir = wait_in_policy_phase(slurm_cluster, lambda: next(iter(sweep.rglob("train_log.jsonl")), None) and
                                   next(iter(sweep.rglob("train_log.jsonl"))).parent, 500)
    [job] = job_ids(sweep)
    slurm_cluster.scontrol("requeue", job)  # as a pre-emption with PreemptMode=REQUEUE: SIGTERM, re-queue
    slurm_cluster.wait_for(lambda: (run_dir / "summary.json").is_file() and
                           read_json(run_dir / "summary.json")["status"] == "interrupted",
                           "the run interrupted")
    stopped = read_json(run_dir / "summary.json")
    assert stopped["error"].startswith("interrupted by SIGTERM after policy step ")
    assert stopped["error"].endswith("(checkpointed)")
    step = stopped["policy_steps_done"]
    assert 500 <= step < 6000
    assert (run_dir / "checkpoints" / "policy.pt").is_file()
    slurm_cluster.wait_for(lambda: release_when_held(slurm_cluster, job) or
                           slurm_cluster.jobs(job).get(job) in ("RUNNING", "COMPLETED"),
                           "the job to start again")
    code, out, err = ended(proc, tmp_path / "launch")
    assert code == 0, err[-3000:]
    log = job_log(sweep, job)
    assert "DUE TO JOB REQUEUE" in log  # Slurm's own line
    assert f"plas: interrupted by SIGTERM after policy step {step} (checkpointed); to resume, run the same " \
           f"command: plas -m " in log and f"hydra.sweep.dir={sweep}" in log
    assert "Bypassing signal SIGTERM" not in log  # plas, not submitit, answered it
    console = (run_dir / "console.log").read_text()
    assert f"policy phase: resuming from step {step}" in console
    done = read_json(run_dir / "summary.json")
    assert done["status"] == "completed" and done["policy_steps_done"] == 6000
    wait_state(slurm_cluster, job, "COMPLETED")
    # the evaluations and log rows of an uninterrupted run, none twice
    evals, train_log = rows(run_dir)
    assert len({(r["phase"], r["step"]) for r in train_log}) == len(train_log)
    assert (evals, train_log) == rows(reference(tmp_path, slurm_env, *extra))

    # a job re-queued once it has finished runs again and trains nothing: it skips its completed directory
    before = (run_dir / "summary.json").read_bytes(), (run_dir / "train_log.jsonl").read_bytes()
    slurm_cluster.scontrol("requeue", job)
    slurm_cluster.wait_for(lambda: release_when_held(slurm_cluster, job) or
                           job_log(sweep, job).count("already completed; skipping") == 1, "the re-run's skip")
    wait_state(slurm_cluster, job, "COMPLETED")
    assert ((run_dir / "summary.json").read_bytes(), (run_dir / "train_log.jsonl").read_bytes()) == before
    log = job_log(sweep, job)
    report(slurm_cluster, f"job {job}; summary when stopped: {stopped['error']}",
           *lines_with(log, "DUE TO JOB REQUEUE", "plas: interrupted", "resuming from", "Bypassing signal",
                       "already completed", "exit code"))


# ---- the time limit ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_job_warned_before_its_time_limit_checkpoints_is_requeued_by_submitit_and_completes(
    tmp_path, slurm_env, slurm_cluster
):
    # one minute a job, warned 15 s before (Slurm sends it at its next check, up to 30 s earlier): a run of
    # more than a minute's training needs several
    extra = ("dataset=hopper-medium", "seed=0", "policy.steps=12000", "eval.every=2000",
             "checkpoint.every=100000")
    sweep = tmp_path / "sweep"
    proc = start(sweep_cmd(sweep, *extra, "hydra.launcher.timeout_min=1", "hydra.launcher.signal_delay_s=15",
                           "hydra.launcher.max_num_timeout=20"), slurm_env, tmp_path / "launch")
    slurm_cluster.wait_for(lambda: bool(job_ids(sweep)), "the job's submission")
    [job] = job_ids(sweep)
    deadline = time.monotonic() + 1500
    while proc.poll() is None and time.monotonic() < deadline:
        release_when_held(slurm_cluster, job)
        time.sleep(1)
    code, out, err = ended(proc, tmp_path / "launch", timeout=60)
    assert code == 0, err[-3000:]
    log = job_log(sweep, job)
    warned = log.count("(submitit re-queues the job: it resumes from there)")
    requeued = re.findall(r"submitit INFO .* - Requeued job \S+ \((\d+) remaining timeouts\)", log)
    assert warned >= 1 and len(requeued) == warned, log[-3000:]  # each warning: one re-queue, by submitit
    assert [int(n) for n in requeued] == list(range(19, 19 - warned, -1))  # counted against max_num_timeout
    assert "interrupted by SIGUSR2" in log and "Job not requeued" not in log
    [run_dir] = run_dirs(sweep).values()
    done = read_json(run_dir / "summary.json")
    assert done["status"] == "completed" and done["policy_steps_done"] == 12000
    wait_state(slurm_cluster, job, "COMPLETED")
    evals, train_log = rows(run_dir)
    assert len({(r["phase"], r["step"]) for r in train_log}) == len(train_log)
    assert (evals, train_log) == rows(reference(tmp_path, slurm_env, *extra))
    report(slurm_cluster, f"job {job}: {warned} warnings",
           *lines_with(log, "plas: interrupted", "Caught signal", "Requeued job", "resuming from",
                       "TIME LIMIT", "DUE TO", "Job completed"))


# ---- cancellation ----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_scancel_leaves_the_run_interrupted_with_the_resume_command_and_the_same_command_completes_it(
    tmp_path, slurm_env, slurm_cluster
):
    # one job at a time: hopper's completes, walker2d's is cancelled in its policy phase
    extra = ("dataset=hopper-medium,walker2d-medium", "seed=0", "policy.steps=6000", "eval.every=500",
             "checkpoint.every=100000", "hydra.launcher.array_parallelism=1")
    sweep = tmp_path / "sweep"
    cmd = sweep_cmd(sweep, *extra)
    proc = start(cmd, slurm_env, tmp_path / "launch")

    def walker() -> Path | None:
        return next((d for j, d in run_dirs_or_logs(sweep).items() if j.startswith("walker2d")), None)

    run_dir = wait_in_policy_phase(slurm_cluster, walker, 500)
    ids = job_ids(sweep)
    assert len(ids) == 2
    hopper_job, walker_job = ids
    subprocess.run(["scancel", walker_job], env=slurm_env, check=True, timeout=60)
    code, out, err = ended(proc, tmp_path / "launch")
    assert code != 0  # the launcher reports the cancelled job
    assert "CANCELLED" in err, err[-3000:]
    wait_state(slurm_cluster, walker_job, "CANCELLED")
    wait_state(slurm_cluster, hopper_job, "COMPLETED")
    stopped = read_json(run_dir / "summary.json")
    assert stopped["status"] == "interrupted"
    assert stopped["error"].startswith("interrupted by SIGTERM after policy step ")
    step = stopped["policy_steps_done"]
    log = job_log(sweep, walker_job)
    line = next(li for li in log.splitlines() if li.startswith("plas: interrupted by SIGTERM"))
    # the sweep's own command, its directory pinned
    assert "; to resume, run the same command: plas -m " in line, line
    assert set(cmd[len(PLAS) + 1:]) <= set(line.split("run the same command: plas -m ")[1].split()), line
    assert "Exited with exit code 143" in log  # (srun's line: 128 + SIGTERM)
    # the same command again: the completed job is skipped, the cancelled one resumes from its step
    r = run(cmd, slurm_env)
    assert r.returncode == 0, r.stderr[-3000:]
    again = [i for i in job_ids(sweep) if i not in ids]
    assert len(again) == 2
    logs = {i: job_log(sweep, i) for i in again}
    assert sum("already completed; skipping" in text for text in logs.values()) == 1
    assert sum(f"policy phase: resuming from step {step}" in text for text in logs.values()) == 1
    assert {read_json(d / "summary.json")["status"] for d in run_dirs(sweep).values()} == {"completed"}
    evals, train_log = rows(run_dir)
    assert len({(r["phase"], r["step"]) for r in train_log}) == len(train_log)
    for i in again:
        wait_state(slurm_cluster, i, "COMPLETED")
    report(slurm_cluster, f"jobs {ids}, then {again}; the launcher's exit code {code}", line,
           *lines_with(err, "UncompletedJobError", "has not produced any output"),
           *lines_with("".join(logs.values()), "already completed", "resuming from"),
           *lines_with(log, "CANCELLED AT", "exit code"))


def run_dirs_or_logs(sweep: Path) -> dict[str, Path]:
    """The sweep's job directories that have a training log, by their path under the sweep."""
    return {p.parent.relative_to(sweep).as_posix(): p.parent for p in sweep.rglob("train_log.jsonl")}


# ---- a failing job; CVAE sharing ---------------------------------------------------------------------------
@pytest.mark.slow
def test_a_job_with_bad_data_is_reported_failed_and_the_others_complete(tmp_path, slurm_env, slurm_cluster):
    bad = Path(slurm_env["D4RL_DATASET_DIR"]) / D4RL["walker2d-medium"][0]
    bad.write_bytes(b"not an HDF5 file\n" * 64)
    sweep = tmp_path / "sweep"
    r = run(sweep_cmd(sweep, "dataset=hopper-medium,walker2d-medium", "seed=0"), slurm_env)
    assert r.returncode != 0
    assert str(bad) in r.stderr, r.stderr[-3000:]
    ids = job_ids(sweep)
    assert len(ids) == 2
    for i in ids:  # plas refused the data in one line: the job itself ended normally, its failure recorded
        wait_state(slurm_cluster, i, "COMPLETED")
    [done] = run_dirs(sweep).values()
    assert read_json(done / "summary.json")["status"] == "completed"
    table = list(csv.DictReader(open(sweep / "summary.csv")))
    assert sorted(r["status"] for r in table) == ["completed", "failed"]
    failed = next(r for r in table if r["status"] == "failed")
    assert str(bad) in failed["error"] and "walker2d-medium" in failed["overrides"]
    report(slurm_cluster, f"jobs {ids}; exit code {r.returncode}", *lines_with(r.stderr, str(bad))[:2])


@pytest.mark.slow
def test_jobs_running_at_the_same_time_on_the_cluster_share_one_cvae(tmp_path, slurm_env, slurm_cluster):
    # two jobs of one (dataset, seed) start together on the node's two CPUs; the CVAE takes a few seconds
    sweep = tmp_path / "sweep"
    r = run(sweep_cmd(sweep, "dataset=hopper-medium", "seed=0", "max_latent_action=mla1,mla2",
                      "cvae.steps=3000"), slurm_env)
    assert r.returncode == 0, r.stderr[-3000:]
    done = {j: read_json(d / "summary.json") for j, d in run_dirs(sweep).items()}
    assert len(done) == 2 and all(s["status"] == "completed" for s in done.values())
    assert sorted(s["cvae_reused"] for s in done.values()) == [False, True]
    assert len({s["cvae_key"] for s in done.values()}) == 1
    assert len(list((tmp_path / "cvae_cache").glob("cvae-*.pt"))) == 1
    logs = "".join(job_log(sweep, i) for i in job_ids(sweep))
    assert "CVAE phase: trained and cached" in logs and "CVAE phase: reusing cached CVAE" in logs
    assert "another job holds" in logs  # the second job waited for the first one's lock
    for i in job_ids(sweep):
        wait_state(slurm_cluster, i, "COMPLETED")
    report(slurm_cluster, *[f"{i}: {li}" for i in job_ids(sweep)
                            for li in lines_with(job_log(sweep, i), "CVAE phase")])


# ---- an Optuna search ----------------------------------------------------------------------------------
def optuna_study(storage: str):
    import optuna

    [name] = optuna.get_all_study_names(storage)
    return optuna.load_study(study_name=name, storage=storage)


@pytest.mark.slow
def test_an_optuna_search_on_slurm_resumes_a_preempted_trial_and_ends_with_n_trials(tmp_path, slurm_env,
                                                                                      slurm_cluster):
    from optuna.trial import TrialState

    data = write_d4rl_file(tmp_path / "data" / "hopper.hdf5")
    sweep = tmp_path / "search"
    cmd = [*PLAS, *search_args(data, f"hydra.sweep.dir={sweep}", "hydra/launcher=slurm",
                               "hydra.launcher.cpus_per_task=1", "hydra.launcher.mem_gb=1",
                               "hydra.sweeper.n_trials=2", "hydra/sweeper/pruner=none",
                               "hydra.sweeper.sampler.seed=0", "policy.steps=6000", "eval.every=1000",
                               "checkpoint.every=100000")]
    proc = start(cmd, slurm_env, tmp_path / "launch")
    run_dir = wait_in_policy_phase(slurm_cluster, lambda: next(iter(run_dirs_or_logs(sweep).values()), None),
                                   500)
    [job] = job_ids(sweep)
    slurm_cluster.scontrol("requeue", job)
    slurm_cluster.wait_for(lambda: release_when_held(slurm_cluster, job) or
                           slurm_cluster.jobs(job).get(job) in ("RUNNING", "COMPLETED") and
                           read_json(run_dir / "summary.json")["status"] != "running",
                           "the trial to start again")
    code, out, err = ended(proc, tmp_path / "launch")
    assert code == 0, err[-3000:]
    log = job_log(sweep, job)
    assert "plas: interrupted by SIGTERM after policy step" in log
    assert "policy phase: resuming from step" in log
    study = optuna_study(f"sqlite:///{sweep / 'optuna.db'}")
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 2
    assert all(len(t.intermediate_values) == 6 for t in study.trials)
    report(slurm_cluster, f"jobs {job_ids(sweep)}; trials {[(t.number, t.state.name) for t in study.trials]}",
           *lines_with(log, "plas: interrupted", "resuming from", "DUE TO"))


@pytest.mark.slow
def test_an_optuna_search_of_two_seeds_per_trial_runs_on_slurm(tmp_path, slurm_env, slurm_cluster):
    """Issue 26 on Slurm: each trial is one Slurm job training its two seeds as batched members, each an
    ordinary run directory; the study records the seeds and every trial's value is the members' mean."""
    from optuna.trial import TrialState

    data = write_d4rl_file(tmp_path / "data" / "hopper.hdf5")
    sweep = tmp_path / "search"
    r = run([*PLAS, *search_args(data, f"hydra.sweep.dir={sweep}", "hydra/launcher=slurm",
                                 "hydra.launcher.cpus_per_task=1", "hydra.launcher.mem_gb=1",
                                 "hydra.sweeper.n_trials=2", "hydra/sweeper/pruner=none",
                                 "hydra.sweeper.sampler.seed=0", "hydra.sweeper.seeds_per_trial=2")],
            slurm_env)
    assert r.returncode == 0, r.stderr[-3000:]
    study = optuna_study(f"sqlite:///{sweep / 'optuna.db'}")
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 2
    assert study.user_attrs.get("plas_seeds") == [0, 1]
    for t in study.trials:
        members = [read_json(p) for p in sorted(sweep.glob(f"trial-{t.number:04d}/seed=*/summary.json"))]
        assert [m["seed"] for m in members] == [0, 1] and {m["status"] for m in members} == {"completed"}
        assert t.value == pytest.approx(sum(m["final_normalized_score"] for m in members) / 2)
    assert (sweep / "best.yaml").is_file()
    for i in job_ids(sweep):
        wait_state(slurm_cluster, i, "COMPLETED")
    report(slurm_cluster, f"jobs {job_ids(sweep)}; trials {[(t.number, t.value) for t in study.trials]}")


# ---- no secret in the cluster's files -----------------------------------------------------------------
@pytest.mark.slow
def test_a_search_on_slurm_with_a_password_in_its_storage_url_leaves_it_in_no_file(
    tmp_path, slurm_env, slurm_cluster, postgres_with_password
):
    from optuna.trial import TrialState
    from postgres_helpers import ESCAPED, PASSWORD

    from plas.sweeps.search import PASSWORD_ENV

    url = postgres_with_password.replace("plas@", f"plas:{ESCAPED}@")
    env = {k: v for k, v in slurm_env.items()
           if k not in ("PGPASSWORD", "PGPASSFILE", "PGSERVICE", PASSWORD_ENV)}
    env["PGPASSFILE"] = str(tmp_path / "no-pgpass")
    data = write_d4rl_file(tmp_path / "data" / "hopper.hdf5")
    sweep = tmp_path / "search"
    r = run([*PLAS, *search_args(data, f"hydra.sweep.dir={sweep}", "hydra/launcher=slurm",
                                 "hydra.launcher.cpus_per_task=1", "hydra.launcher.mem_gb=1",
                                 f"hydra.sweeper.storage={url}", "hydra/sweeper/sampler=grid",
                                 "policy.max_latent_action=choice(0.5,1.0)", "hydra/sweeper/pruner=none",
                                 "hydra.sweeper.n_trials=2", "hydra.sweeper.n_jobs=2")], env)
    assert r.returncode == 0, r.stderr[-3000:]
    study = optuna_study(url)
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 2
    assert all(len(t.intermediate_values) == 2 for t in study.trials)  # reported from the Slurm jobs
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    submitit = [p for p in files if ".submitit" in p.parts]
    assert any(p.name.endswith("_submitted.pkl") for p in submitit)
    assert any(p.name.endswith("_log.out") for p in submitit) and any(p.suffix == ".sh" for p in submitit)
    for secret in (PASSWORD, ESCAPED):
        assert secret not in r.stdout + r.stderr
        leaks = [p for p in files if secret.encode() in p.read_bytes()]
        assert not leaks, f"the password is in {leaks}"
    # (Slurm's controller keeps each job's environment, which holds PLAS_OPTUNA_PASSWORD, in its state folder)
    state = [p for p in (slurm_cluster.base / "state").rglob("*") if p.is_file()]
    held = [str(p.relative_to(slurm_cluster.base)) for p in state if PASSWORD.encode() in p.read_bytes()]
    report(slurm_cluster, f"jobs {job_ids(sweep)}; {len(files)} files searched ({len(submitit)} under "
           f".submitit/); Slurm's state folder files holding it: {held}")
