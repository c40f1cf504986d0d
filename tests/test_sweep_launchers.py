"""Tiny real multiruns of an appendix sweep through Hydra's launchers: parallel jobs (joblib) share one CVAE,
a failing job keeps the others' results, the summary table, re-launching skips completed jobs and resumes
interrupted ones; the same sweep through submitit's local executor (the Slurm path)."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import pytest
from conftest import PLAS, write_d4rl_file

from plas.files import read_json, write_json


def tiny_sweep(tmp_path: Path, *extra: str) -> list[str]:
    data = write_d4rl_file(tmp_path / "data" / "hopper.hdf5")
    return [
        *PLAS,
        "-m",
        "+sweep=figure6",
        "experiment=debug",
        "dataset=hopper-medium",
        f"dataset.path={data}",
        "seed=0",
        "eval.episodes=1",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
        *extra,
    ]


def summaries(sweep_dir: Path) -> dict[str, dict]:
    return {
        p.parent.relative_to(sweep_dir).as_posix(): json.loads(p.read_text())
        for p in sweep_dir.rglob("summary.json")
    }


def table(sweep_dir: Path) -> list[dict]:
    with open(sweep_dir / "summary.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow  # a parallel sweep of several jobs (about 40 s on 2 cores)
def test_joblib_jobs_share_one_cvae_a_failure_keeps_the_rest_and_relaunch_skips_or_resumes(
    tmp_path, plas_env
):
    # 4 jobs on one (dataset, seed), 3 at a time; the max latent action -1 is refused before training.
    cmd = tiny_sweep(tmp_path, "max_latent_action=mla2", "policy.max_latent_action=0.5,1.0,2.0,-1.0",
                     "hydra/launcher=joblib", "hydra.launcher.n_jobs=3")
    r = subprocess.run(cmd, env=plas_env, capture_output=True, text=True, timeout=600)
    assert r.returncode != 0  # Hydra reports the failed job at the end of the sweep ...
    assert "policy.max_latent_action" in r.stderr
    sweep = tmp_path / "sweep"
    done = summaries(sweep)  # ... after the other jobs finished
    assert sorted(s["max_latent_action"] for s in done.values()) == [0.5, 1.0, 2.0]
    assert all(s["status"] == "completed" for s in done.values())
    # the three parallel jobs trained exactly one CVAE between them; the others waited for it and reused it
    assert sorted(s["cvae_reused"] for s in done.values()) == [False, True, True]
    assert len({s["cvae_key"] for s in done.values()}) == 1
    assert len(list((tmp_path / "cvae_cache").glob("cvae-*.pt"))) == 1
    # each job's console output (in a joblib worker process) is in its own run directory, with its policy file
    for job in done:
        console = (sweep / job / "console.log").read_text()
        assert f"results in {sweep / job}" in console and "policy: 100%" in console, console
        assert (sweep / job / "policy.pt").is_file()
    rows = table(sweep)
    assert len(rows) == 4
    assert sorted(r["status"] for r in rows) == ["completed"] * 3 + ["failed"]
    failed = next(r for r in rows if r["status"] == "failed")
    assert "policy.max_latent_action" in failed["error"] and "-1.0" in failed["overrides"]
    assert "4 jobs: 3 completed, 1 failed" in (sweep / "summary.md").read_text()
    # the analysis reads Hydra's own multirun.yaml: the refused job is the one of the 4 with no run directory
    from analysis.runs import sweep_gaps

    [gap] = sweep_gaps([sweep])
    assert gap.expected == 4 and not gap.note
    assert [o for job in gap.missing for o in job if o.startswith("policy.")] == [
        "policy.max_latent_action=-1.0"
    ]

    # An interrupted job (summary says running, checkpoint kept) resumes; completed ones are skipped.
    interrupted = next(p for p in sweep.rglob("summary.json") if "policy.max_latent_action=1.0" in str(p))
    s = read_json(interrupted)
    write_json({**s, "status": "running"}, interrupted)
    r2 = subprocess.run(
        tiny_sweep(tmp_path, "max_latent_action=mla2", "policy.max_latent_action=0.5,1.0,2.0"),
        env=plas_env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert r2.stdout.count("already completed; skipping") == 2
    assert "policy phase: resuming from step 50" in r2.stdout
    assert json.loads(interrupted.read_text())["status"] == "completed"
    assert len(list((tmp_path / "cvae_cache").glob("cvae-*.pt"))) == 1


@pytest.mark.slow  # about 40 s here: submitit starts and polls a process per job
def test_submitit_local_runs_the_sweep(tmp_path, plas_env):
    cmd = tiny_sweep(tmp_path, "max_latent_action=mla0.5,mla3", "hydra/launcher=submitit_local",
                     "hydra.launcher.timeout_min=10", "hydra.launcher.cpus_per_task=1")
    r = subprocess.run(cmd, env=plas_env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    sweep = tmp_path / "sweep"
    done = summaries(sweep)
    assert sorted(done) == ["hopper-medium/eval.episodes=1/experiment=debug/max_latent_action=mla0.5/seed=0",
                            "hopper-medium/eval.episodes=1/experiment=debug/max_latent_action=mla3/seed=0"]
    assert all(s["status"] == "completed" for s in done.values())
    assert sorted(s["max_latent_action"] for s in done.values()) == [0.5, 3.0]
    assert list(sweep.rglob(".submitit"))  # it really went through submitit (its job folders)
    assert [r["status"] for r in table(sweep)] == ["completed", "completed"]


@pytest.mark.slow
def test_full_listing_of_every_appendix_sweep_through_the_list_launcher(tmp_path, plas_env):
    for name, n, cvaes in (
        ("figure6", 144, 36),
        ("figure7", 216, 36),
        ("tables2-3", 78, 39),
        ("tables4-5", 216, 72),
    ):
        r = subprocess.run(
            [*PLAS, "-m", f"+sweep={name}", "hydra/launcher=list", f"hydra.sweep.dir={tmp_path / name}"],
            env=plas_env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert r.returncode == 0, r.stderr[-2000:]
        assert f"{n} jobs (0 already completed), {cvaes} distinct CVAEs" in r.stdout


@pytest.mark.slow
def test_a_sweep_killed_mid_run_resumes_its_job_from_the_checkpoint(tmp_path, plas_env):
    import os
    import signal
    import time

    cmd = tiny_sweep(tmp_path, "max_latent_action=mla1", "policy.steps=1000", "checkpoint.every=50",
                     "eval.every=1000")
    proc = subprocess.Popen(cmd, env=plas_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    sweep = tmp_path / "sweep"
    deadline = time.time() + 300
    while not list(sweep.rglob("checkpoints/policy.pt")) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # as a pre-empted job: no chance to clean up
    proc.wait()
    (summary,) = summaries(sweep).values()
    assert summary["status"] == "running"
    r = subprocess.run(cmd, env=plas_env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    step = int(r.stdout.split("policy phase: resuming from step ")[1].split()[0])
    assert 50 <= step < 1000 and step % 50 == 0
    (summary,) = summaries(sweep).values()
    assert summary["status"] == "completed" and summary["policy_steps_done"] == 1000
    assert summary["cvae_reused"] is True  # the CVAE finished before the kill and came from the cache
