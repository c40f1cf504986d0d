"""Issue 14, class 6 (interruptions): SIGINT, SIGTERM and SIGKILL sent for real to `plas`, `plas -m` and
`plas-batched` at a given training step. Checked: the exit code, the status, the console line (and that the
command it prints resumes the run), no traceback, each (phase, step) of the log once, and a resumed run equal
to an uninterrupted one. The training loop's side of it is tested in-process below."""

import os
import pty
import signal
import subprocess
import sys
import time

import pytest
import torch
from conftest import PLAS
from fault_helpers import (
    STEPS,
    Job,
    assert_no_traceback,
    assert_same_run,
    fault_data,
    fault_env,
    log_rows,
    reference_run,
    resume_command,
    run,
    summary,
)

from plas.cli.train import main as train_main
from plas.train import interrupt
from plas.train.interrupt import Interrupted, resume_line
from plas.train.loop import train_loop
from plas.train.run_dir import RunDirectory

BATCHED = [sys.executable, "-m", "plas.cli.batched"]


def only_dir(pattern_root, pattern: str):
    found = list(pattern_root.glob(pattern))
    return found[0] if len(found) == 1 else None


def last_line(job: Job) -> str:
    return job.stderr.strip().splitlines()[-1]


@pytest.mark.slow  # two signals, two resumes; the SIGKILL and sweep-job Ctrl-C tests stay in the default run
def test_sigterm_in_the_cvae_phase_then_ctrl_c_in_the_policy_phase_resume_exactly(tmp_path, tmp_path_factory,
                                                                                   plas_env):
    data, reference, env = fault_data(tmp_path_factory), reference_run(tmp_path_factory), fault_env(plas_env)
    cache = tmp_path / "cvae_cache"
    # no hydra.run.dir: the clock names the run directory, so the resume line must name it
    job = Job([*STEPS, f"dataset.path={data}"], env, tmp_path / "1", cwd=tmp_path)
    job.wait_for(
        lambda: only_dir(tmp_path, "outputs/runs/hopper-medium/*/train_log.jsonl"), "the run directory"
    )
    run_dir = only_dir(tmp_path, "outputs/runs/hopper-medium/*")
    job.wait_for_step(run_dir, "cvae", 50)
    assert job.kill(signal.SIGTERM) == 143
    assert_no_traceback(job)
    line = last_line(job)
    assert line.startswith("plas: interrupted by SIGTERM after cvae step ") and "(checkpointed)" in line, line
    step = int(line.split("after cvae step ")[1].split()[0])
    assert f"hydra.run.dir={run_dir}" in line
    s = summary(run_dir)
    assert s["status"] == "interrupted" and s["error"] == line.split("plas: ")[1].split(";")[0]
    partial = only_dir(cache, "cvae-*.partial.pt")
    assert partial is not None and torch.load(partial, weights_only=False)["step"] == step
    assert max(r["step"] for r in log_rows(run_dir)) == step - step % 10

    job = Job(resume_command(job.stderr), env, tmp_path / "2", program=[], cwd=tmp_path)
    job.wait_for_step(run_dir, "policy", 50)
    assert job.kill(signal.SIGINT) == 130
    assert_no_traceback(job)
    assert f"CVAE phase: resuming from step {step} ({partial})" in job.stdout
    line = last_line(job)
    assert (
        line.startswith("plas: interrupted by SIGINT after policy step ")
        and line.count("hydra.run.dir=") == 1
    )
    step = int(line.split("after policy step ")[1].split()[0])
    assert summary(run_dir)["status"] == "interrupted" and summary(run_dir)["policy_steps_done"] == step
    assert torch.load(run_dir / "checkpoints" / "policy.pt", weights_only=False)["step"] == step

    job = run(resume_command(job.stderr), env, tmp_path / "3", program=[], cwd=tmp_path)
    assert job.proc.returncode == 0, job.stderr[-3000:]
    assert f"policy phase: resuming from step {step}" in job.stdout
    assert_same_run(run_dir, reference / "run")
    assert not list(cache.glob("*.partial.pt"))


# (one phase by default)
@pytest.mark.parametrize("phase", [pytest.param("cvae", marks=pytest.mark.slow), "policy"])
def test_sigkill_before_the_first_checkpoint_and_killed_writes_leave_nothing_on_the_next_start(
        tmp_path, tmp_path_factory, plas_env, command, phase):
    """The kill leaves the log's rows of the phase after the last checkpoint (here: no checkpoint at all), and
    the temporary files of writes it cut short (made here as such a kill leaves them); the next start removes
    them and logs each step once."""
    data, reference = fault_data(tmp_path_factory), reference_run(tmp_path_factory)
    env, run_dir, cache = fault_env(plas_env), tmp_path / "run", tmp_path / "cvae_cache"
    args = [*STEPS, f"dataset.path={data}", f"hydra.run.dir={run_dir}", "checkpoint.every=100000"]
    if phase == "policy":  # the CVAE trained and cached by a first run
        cache.mkdir()
        for f in (reference / "cache").glob("cvae-*"):
            (cache / f.name).write_bytes(f.read_bytes())
    job = Job(args, env, tmp_path / "1")
    job.wait_for_step(run_dir, phase, 50)
    assert job.kill(signal.SIGKILL) == -signal.SIGKILL
    assert summary(run_dir)["status"] == "running"
    assert not (run_dir / "checkpoints" / "policy.pt").exists() and not list(cache.glob("*.partial.pt"))
    assert any(r["phase"] == phase for r in log_rows(run_dir))
    key = only_dir(cache, "cvae-*.lock").name[len("cvae-"):-len(".lock")]
    stale = [run_dir / ".summary.json.k1ll3d.tmp", run_dir / "checkpoints" / ".policy.pt.k1ll3d.tmp",
             cache / f".cvae-{key}.partial.pt.k1ll3d.tmp", cache / f".cvae-{key}.pt.k1ll3d.tmp"]
    for path in stale:
        path.write_bytes(b"half a file")
    with open(run_dir / "train_log.jsonl", "a") as f:
        f.write('{"phase": "' + phase + '", "step": 99')  # a row the kill cut short

    umask = os.umask(0o077)  # the next start: plas's main() in-process, as the console script calls it
    try:
        done = command(train_main, *args, env={k: env[k] for k in ("PLAS_CVAE_CACHE", "PLAS_DATA_DIR")})
    finally:
        os.umask(umask)
    assert done.code == 0, done.err[-3000:]
    assert not [p for p in stale if p.exists()]
    if phase == "cvae":
        assert_same_run(run_dir, reference / "run")
    else:  # the CVAE came from the cache: the policy phase's rows equal the uninterrupted run's
        assert [r for r in log_rows(run_dir)] == [
            r for r in log_rows(reference / "run") if r["phase"] == "policy"
        ]
    # umask 077: the files are the user's only
    for path in (
        run_dir / "summary.json",
        run_dir / "checkpoints" / "final_policy.pt",
        run_dir / "train_log.jsonl",
    ):
        assert path.stat().st_mode & 0o077 == 0, path


def test_ctrl_c_in_a_sweep_job_resumes_with_the_sweep_directory(tmp_path, tmp_path_factory, plas_env):
    data, reference, env = fault_data(tmp_path_factory), reference_run(tmp_path_factory), fault_env(plas_env)
    job = Job(["-m", *STEPS, f"dataset.path={data}", "seed=0"], env, tmp_path / "1", cwd=tmp_path)
    job.wait_for(lambda: only_dir(tmp_path, "outputs/multirun/*/0/train_log.jsonl"), "the job's directory")
    run_dir = only_dir(tmp_path, "outputs/multirun/*/0")
    job.wait_for_step(run_dir, "policy", 30)
    assert job.kill(signal.SIGINT) == 130
    assert_no_traceback(job)
    assert f"hydra.sweep.dir={run_dir.parent}" in last_line(job)
    assert summary(run_dir)["status"] == "interrupted"
    job = run(resume_command(job.stderr), env, tmp_path / "2", program=[], cwd=tmp_path)
    assert job.proc.returncode == 0, job.stderr[-3000:]
    assert_same_run(run_dir, reference / "run")


@pytest.mark.slow  # plas-batched under SIGTERM; the signal tests of single runs stay in the default run
def test_sigterm_stops_plas_batched_checkpointed_and_the_same_command_resumes_it_exactly(
        tmp_path, tmp_path_factory, plas_env):
    data, env, out = fault_data(tmp_path_factory), fault_env(plas_env), tmp_path / "batched"
    args = ["--members", "policy.max_latent_action=1,2", "--out", str(out), *STEPS, f"dataset.path={data}"]
    job = Job(args, env, tmp_path / "1", program=BATCHED)
    job.wait_for_step(out / "0", "policy", 30)
    assert job.kill(signal.SIGTERM) == 143
    assert_no_traceback(job)
    line = last_line(job)
    assert (
        line.startswith("plas-batched: interrupted by SIGTERM after policy step ")
        and "(checkpointed); to resume, run the same command: plas-batched --members" in line
    ), line
    step = int(line.split("policy step ")[1].split()[0])
    assert 30 <= step < 600
    assert [summary(out / k)["status"] for k in "01"] == ["interrupted", "interrupted"]
    assert [summary(out / k)["policy_steps_done"] for k in "01"] == [step, step]
    job = run(resume_command(job.stderr)[1:], env, tmp_path / "2", program=BATCHED)
    assert job.proc.returncode == 0, job.stderr[-3000:]
    assert "reusing cached CVAE" in job.stdout
    assert f"resuming from step {step} (the members' checkpoints)" in job.stdout
    # the same command uninterrupted, with a CVAE cache of its own (so it trains the CVAE as the first
    # attempt above did)
    ref = tmp_path / "reference"
    reference_env = {**env, "PLAS_CVAE_CACHE": str(tmp_path / "reference-cache")}
    job = run([*args[:3], str(ref), *args[4:]], reference_env, tmp_path / "3", program=BATCHED)
    assert job.proc.returncode == 0, job.stderr[-3000:]
    for k in "01":
        assert_same_run(out / k, ref / k)


# ---- in-process: the training loop and the handler
# -------------------------------------------------------------
def loop(updates, steps=100, checkpoint_every=50):
    saved = []

    def update():
        if updates:
            updates.pop(0)()
        return {"loss": torch.tensor(1.0)}

    with interrupt.handling(), pytest.raises(Interrupted) as e:
        train_loop("cvae", update, steps=steps, start_step=0, log_every=5, checkpoint_every=checkpoint_every,
                   on_log=lambda s, m: "", save=saved.append)
    return e.value, saved


def test_a_signal_stops_the_loop_after_the_step_it_came_in_which_is_saved():
    def nothing():
        return None
    e, saved = loop([nothing] * 6 + [lambda: os.kill(os.getpid(), signal.SIGINT)])
    assert (e.phase, e.step, e.resume_step, saved, e.exit_code) == ("cvae", 7, 7, [7], 130)
    assert e.where() == "interrupted by SIGINT after cvae step 7 (checkpointed)"
    assert isinstance(e, KeyboardInterrupt)  # what code that handles Ctrl-C catches


def test_a_second_signal_stops_at_once_and_the_run_resumes_from_its_last_checkpoint():
    def twice():
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGTERM)

    def nothing():
        return None
    e, saved = loop([nothing] * 60 + [twice])
    assert (e.step, e.resume_step, saved, e.exit_code) == (60, 50, [50], 143)
    assert e.where() == "interrupted by SIGTERM after cvae step 60 (resumes from step 50)"
    e, saved = loop([nothing, twice])
    assert (
        e.where() == "interrupted by SIGTERM after cvae step 1 (the cvae phase starts again)" and saved == []
    )


def test_outside_the_loop_a_signal_stops_at_once_then_one_more_is_ignored_and_the_handlers_are_restored():
    before = signal.getsignal(signal.SIGTERM)
    with interrupt.handling():
        with pytest.raises(Interrupted) as e:
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):
                pass
        # while the run writes its status: ignored (a third would end it)
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(1000):
            pass
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    assert e.value.where() == "interrupted by SIGTERM" and signal.getsignal(signal.SIGTERM) == before


def test_the_resume_line_pins_the_run_directory_only_where_the_command_did_not():
    e = Interrupted(signal.SIGINT)
    e.run_dir = "/r/2026_seed0"
    line = resume_line("plas", ["plas", "seed=1", "dataset.path=/my data.h5"], e, "hydra.run.dir")
    assert line == ("plas: interrupted by SIGINT; to resume, run the same command: plas seed=1 "
                    "'dataset.path=/my data.h5' hydra.run.dir=/r/2026_seed0")
    line = resume_line("plas", ["plas", "hydra.run.dir=x"], e, "hydra.run.dir")
    assert line.endswith("command: plas hydra.run.dir=x")


def test_the_first_row_a_phase_logs_replaces_what_an_interrupted_attempt_logged_from_there(tmp_path):
    rows = [{"phase": "cvae", "step": s} for s in (10, 20, 30)] + [
        {"phase": "policy", "step": s} for s in (10, 20)
    ]
    (tmp_path / "train_log.jsonl").write_text("".join(f'{{"phase": "{r["phase"]}", "step": {r["step"]}}}\n'
                                                      for r in rows) + '{"phase": "pol')
    (tmp_path / ".eval.csv.abc.tmp").write_text("half")
    d = RunDirectory(tmp_path)
    d.create()
    assert not (tmp_path / ".eval.csv.abc.tmp").exists()
    d.log({"phase": "policy", "step": 20, "loss": 1.0})
    d.log({"phase": "policy", "step": 30, "loss": 1.0})
    assert [(r["phase"], r["step"]) for r in log_rows(tmp_path)] == [
        ("cvae", 10), ("cvae", 20), ("cvae", 30), ("policy", 10), ("policy", 20), ("policy", 30)]
    assert log_rows(tmp_path)[-2]["loss"] == 1.0


# The console script `plas` as installed (import plas.cli.train, call main()), with its argv[0], but saying
# when plas.cli (the first package it imports, which installs the one-line Ctrl-C hook) is imported: the test
# waits for that file, not for a fixed time that races the interpreter's start.
IMPORTING = """import pathlib, sys
sys.argv[0] = "plas"
import plas.cli
pathlib.Path(sys.argv.pop(1)).touch()
from plas.cli.train import main
sys.exit(main())
"""


def test_ctrl_c_while_the_command_still_imports_is_one_line_and_leaves_nothing(
    tmp_path, tmp_path_factory, plas_env
):
    # torch, Hydra and Gymnasium take seconds to import, before any handler of the command is installed
    run_dir, importing = tmp_path / "run", tmp_path / "importing"
    job = Job(
        [str(importing), *STEPS, f"dataset.path={fault_data(tmp_path_factory)}", f"hydra.run.dir={run_dir}"],
        fault_env(plas_env),
        tmp_path / "out",
        program=[sys.executable, "-c", IMPORTING],
        # SIGINT as a terminal leaves it (a shell's background job, such as a CI step, passes it on ignored,
        # and Python then installs no KeyboardInterrupt handler)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    job.wait_for(importing.exists, "the command importing its packages")
    job.proc.send_signal(signal.SIGINT)
    assert job.wait() in (-signal.SIGINT, 130)  # (130 where the signal came after the command's handler)
    assert_no_traceback(job)
    assert last_line(job).startswith("plas: interrupted by SIGINT"), job.stderr[-2000:]
    assert not run_dir.exists()


@pytest.mark.slow  # a signal and a resume; SIGHUP's handler is checked in the default run just below
def test_sighup_from_a_closed_terminal_stops_the_run_checkpointed_and_the_same_command_resumes_exactly(
        tmp_path, tmp_path_factory, plas_env):
    data, reference, env = fault_data(tmp_path_factory), reference_run(tmp_path_factory), fault_env(plas_env)
    run_dir = tmp_path / "run"
    args = [*STEPS, f"dataset.path={data}", f"hydra.run.dir={run_dir}"]
    terminal, child = pty.openpty()
    proc = subprocess.Popen([*PLAS, *args], env=env, stdout=child, stderr=child,
                            preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_DFL))  # (not nohup's)
    os.close(child)
    while not any(r["phase"] == "policy" and r["step"] >= 50 for r in log_rows(run_dir, strict=False)):
        assert proc.poll() is None
        time.sleep(0.01)
    os.close(terminal)  # the terminal is gone: the last line cannot be written, the exit code says it
    proc.send_signal(signal.SIGHUP)
    assert proc.wait(timeout=120) == 128 + signal.SIGHUP
    s = summary(run_dir)
    assert s["status"] == "interrupted" and s["error"].startswith("interrupted by SIGHUP after policy step ")
    assert (
        torch.load(run_dir / "checkpoints" / "policy.pt", weights_only=False)["step"]
        == s["policy_steps_done"]
    )
    job = run(args, env, tmp_path / "2")
    assert job.proc.returncode == 0, job.stderr[-3000:]
    assert_same_run(run_dir, reference / "run")


def test_sighup_is_handled_like_sigterm_unless_ignored_as_under_nohup():
    before = signal.signal(signal.SIGHUP, signal.SIG_DFL)
    try:
        with interrupt.handling():
            with pytest.raises(Interrupted) as e:
                os.kill(os.getpid(), signal.SIGHUP)
                for _ in range(1000):
                    pass
        assert e.value.exit_code == 129 and e.value.where() == "interrupted by SIGHUP"
        signal.signal(signal.SIGHUP, signal.SIG_IGN)  # nohup
        with interrupt.handling():
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, before)
