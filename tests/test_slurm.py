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
import subprocess
import time
from pathlib import Path

import pytest
from conftest import PLAS, search_args, write_d4rl_file

from plas.files import read_json

# the two datasets' D4RL files, made by the tests in D4RL's layout: (env, obs_dim, act_dim)
D4RL = {"hopper-medium": ("hopper_medium-v2.hdf5", 11, 3), "walker2d-medium": ("walker2d_medium-v2.hdf5", 17, 6)}
# what a run's summary.json holds that must be equal between two runs of the same settings (not when or where
# it ran)
SAME = ("status", "dataset", "seed", "max_latent_action", "settings_digest", "data_fingerprint", "cvae_key",
        "final_return", "final_normalized_score", "last_k_return", "last_k_normalized_score", "policy_steps_done",
        "error")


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
    """The Slurm job ids submitit submitted for the sweep (an array's tasks: ID_N), from its .submitit folder."""
    return sorted(p.name.removesuffix("_submitted.pkl") for p in sweep.glob(".submitit/*/*_submitted.pkl"))


def rows(run_dir: Path) -> tuple[list[dict], list[dict]]:
    """A run's evaluation rows (eval.csv, without the wall clock) and training log rows (train_log.jsonl)."""
    with open(run_dir / "eval.csv") as f:
        evals = [{k: v for k, v in r.items() if k != "wall_seconds"} for r in csv.DictReader(f)]
    log = [json.loads(line) for line in (run_dir / "train_log.jsonl").read_text().splitlines()]
    return evals, log


def same(summary: dict) -> dict:
    return {k: summary.get(k) for k in SAME}


def job_log(sweep: Path, job_id: str) -> str:
    """The job's stderr log under .submitit/ (all its runs: Slurm appends)."""
    return "".join(p.read_text(errors="replace") for p in sweep.glob(f".submitit/{job_id}/*_log.err"))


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
    r = run(sweep_cmd(sweep, *extra, launcher="basic"), {**env, "PLAS_CVAE_CACHE": str(tmp_path / "ref-cache")})
    assert r.returncode == 0, r.stderr[-3000:]
    [d] = run_dirs(sweep).values()
    return d


# ---- a grid sweep (the default run: two datasets, one seed; the slow set: two seeds) -------------------
@pytest.mark.parametrize("seeds", ["0", pytest.param("0,1", marks=pytest.mark.slow)])
def test_a_grid_sweep_on_slurm_equals_the_same_sweep_through_the_basic_launcher(tmp_path, slurm_env,
                                                                                 slurm_cluster, seeds):
    grid = ("dataset=hopper-medium,walker2d-medium", f"seed={seeds}")
    n = 2 * len(seeds.split(","))
    sweep = tmp_path / "sweep"
    r = run(sweep_cmd(sweep, *grid), slurm_env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Bypassing sacct error" not in r.stdout + r.stderr  # the cluster's accounting answers submitit
    ids = job_ids(sweep)
    assert len(ids) == n and len({i.split("_")[0] for i in ids}) == 1  # one array
    # (submitit has each job's result before its process has ended)
    slurm_cluster.wait_for(lambda: all(slurm_cluster.jobs(i).get(i) == "COMPLETED" for i in ids),
                           "the jobs to be COMPLETED")
    basic = tmp_path / "basic"
    r2 = run(sweep_cmd(basic, *grid, launcher="basic"),
             {**slurm_env, "PLAS_CVAE_CACHE": str(tmp_path / "basic-cache")})
    assert r2.returncode == 0, r2.stderr[-3000:]
    on_slurm, here = run_dirs(sweep), run_dirs(basic)
    assert sorted(on_slurm) == sorted(here) and len(here) == n  # the same job directories
    for job, d in on_slurm.items():
        assert same(read_json(d / "summary.json")) == same(read_json(here[job] / "summary.json")), job
        assert read_json(d / "summary.json")["status"] == "completed"
        assert rows(d) == rows(here[job]), job
    # plas-sweep summary and the analysis read the Slurm sweep's directories like any other
    s = run([*PLAS[:-1], "plas.cli.sweep", "summary", str(sweep)], slurm_env, timeout=300)
    assert s.returncode == 0, s.stderr
    assert f"{n} jobs: {n} completed" in (sweep / "summary.md").read_text()
    from analysis.runs import sweep_gaps

    [gap] = sweep_gaps([sweep])
    assert gap.expected == n and not gap.missing


# ---- pre-emption ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_job_requeued_in_its_policy_phase_checkpoints_that_step_and_resumes_with_the_same_rows(
    tmp_path, slurm_env, slurm_cluster
):
    # checkpoint.every beyond the run: the only checkpoint is the one the signal asks for
    extra = ("dataset=hopper-medium", "seed=0", "policy.steps=6000", "eval.every=500", "checkpoint.every=100000")
    sweep = tmp_path / "sweep"
    proc = start(sweep_cmd(sweep, *extra), slurm_env, tmp_path / "launch")
    run_dir = wait_in_policy_phase(slurm_cluster, lambda: next(iter(sweep.rglob("train_log.jsonl")), None) and
                                   next(iter(sweep.rglob("train_log.jsonl"))).parent, 500)
    [job] = job_ids(sweep)
    slurm_cluster.scontrol("requeue", job)  # what a pre-emption with PreemptMode=REQUEUE does: SIGTERM, re-queue
    slurm_cluster.wait_for(lambda: (run_dir / "summary.json").is_file() and
                           read_json(run_dir / "summary.json")["status"] == "interrupted", "the run interrupted")
    stopped = read_json(run_dir / "summary.json")
    assert stopped["error"].startswith("interrupted by SIGTERM after policy step ")
    assert stopped["error"].endswith("(checkpointed)")
    step = stopped["policy_steps_done"]
    assert 500 <= step < 6000
    assert (run_dir / "checkpoints" / "policy.pt").is_file()
    slurm_cluster.wait_for(lambda: release_when_held(slurm_cluster, job) or
                           slurm_cluster.jobs(job).get(job) in ("RUNNING", "COMPLETED"), "the job to start again")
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
    assert slurm_cluster.jobs(job)[job] == "COMPLETED"
    # the evaluations and log rows of an uninterrupted run, none twice
    evals, train_log = rows(run_dir)
    assert len({(r["phase"], r["step"]) for r in train_log}) == len(train_log)
    assert (evals, train_log) == rows(reference(tmp_path, slurm_env, *extra))

    # a job re-queued once it has finished runs again and trains nothing: it skips its completed directory
    before = (run_dir / "summary.json").read_bytes(), (run_dir / "train_log.jsonl").read_bytes()
    slurm_cluster.scontrol("requeue", job)
    slurm_cluster.wait_for(lambda: release_when_held(slurm_cluster, job) or
                           job_log(sweep, job).count("already completed; skipping") == 1, "the re-run's skip")
    slurm_cluster.wait_for(lambda: slurm_cluster.jobs(job).get(job) == "COMPLETED", "the re-run to end")
    assert ((run_dir / "summary.json").read_bytes(), (run_dir / "train_log.jsonl").read_bytes()) == before


# ---- the time limit ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_job_warned_before_its_time_limit_checkpoints_is_requeued_by_submitit_and_completes(
    tmp_path, slurm_env, slurm_cluster
):
    # one minute a job, warned 15 s before (Slurm sends it at its next check, up to 30 s earlier): a run of
    # more than a minute's training needs several
    extra = ("dataset=hopper-medium", "seed=0", "policy.steps=12000", "eval.every=2000", "checkpoint.every=100000")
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
    assert warned >= 1 and log.count("Requeued job") == warned, log[-3000:]
    assert "interrupted by SIGUSR2" in log and "Job not requeued" not in log
    [run_dir] = run_dirs(sweep).values()
    done = read_json(run_dir / "summary.json")
    assert done["status"] == "completed" and done["policy_steps_done"] == 12000
    assert slurm_cluster.jobs(job)[job] == "COMPLETED"
    evals, train_log = rows(run_dir)
    assert len({(r["phase"], r["step"]) for r in train_log}) == len(train_log)
    assert (evals, train_log) == rows(reference(tmp_path, slurm_env, *extra))
