"""The run pipeline (plas.train.runner): one order for a run and for K batched members, the end status decided
in one place from the exception type (plas.train.outcome), one "completed?" answer (plas.train.completion),
and the faults that used to leak a traceback, each made for real: a CVAE cache folder that cannot be made, the
cache's lock made a directory, the run's `checkpoints` made a plain file, and a killed writer's temporary file
of the decoder baseline in the cache."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch
from conftest import PLAS, write_d4rl_file

from plas.config import Config, SettingError, compose
from plas.data.transitions import DatasetError
from plas.files import UnsafeFile
from plas.train.completion import completed
from plas.train.interrupt import Interrupted
from plas.train.loop import Diverged, Pruned
from plas.train.outcome import ending
from plas.train.prepare import typed
from plas.train.run_dir import RunBusy, RunRefused, read_summary
from plas.train.runner import run

TINY = ["experiment=debug", "dataset=hopper-medium", "dataset.env_id=null", "cvae.steps=20",
        "policy.steps=20", "log.every=10", "checkpoint.every=10"]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return write_d4rl_file(tmp_path_factory.mktemp("data") / "tiny.hdf5", n=200)


def settings(data: Path, cache: Path, *more: str) -> Config:
    return typed(compose([*TINY, f"dataset.path={data}", f"cvae_cache_dir={cache}", *more]))


# ---- the end status: one decision, from the exception's type ----------------------------------------------
def test_the_end_status_comes_from_the_exception_type_not_its_message():
    stop = Interrupted(15)
    stop.phase, stop.step, stop.resume_step = "policy", 30, 20
    cases = {
        Diverged("policy phase diverged at step 3"): ("diverged", True, None),
        Pruned(5, "pruned at step 5"): ("pruned", True, None),
        stop: ("interrupted", False, None),
        KeyboardInterrupt(): ("interrupted", False, None),
        SettingError("setting 'seed' must be >= 0"): ("failed", False, "setting 'seed' must be >= 0"),
        DatasetError("no transitions"): ("failed", False, "no transitions"),
        RunRefused("another run"): ("failed", False, "another run"),
        UnsafeFile(Path("x.pt"), "code"): ("failed", False, str(UnsafeFile(Path("x.pt"), "code"))),
        # a message that mentions a setting is still a crash: the type decides
        RuntimeError("setting 'x' broke"): ("failed", False, None),
        OSError(28, "No space left on device", "/full/f"): (
            "failed", False, "/full/f: No space left on device; free some space and run the same command "
                             "again (it resumes from the last checkpoint)"),
    }
    for e, (status, final, refusal) in cases.items():
        how = ending(e)
        assert (how.status, how.final, how.refusal) == (status, final, refusal), e
    assert ending(stop).error == stop.where()
    assert ending(RunBusy("busy")).busy and not ending(RunRefused("x")).busy
    assert ending(RuntimeError("boom")).error == "RuntimeError: boom"


# ---- one pipeline: a run, its skip, its state in summary.json ---------------------------------------------
def test_a_run_completes_and_the_same_command_is_skipped_by_the_one_completed_answer(data, tmp_path, capsys):
    cfg = settings(data, tmp_path / "cache")
    summary = run(cfg, tmp_path / "run")
    assert summary["status"] == "completed" and summary["policy_steps_done"] == 20
    assert summary["cvae_reused"] is False and summary["cvae_key"] and summary["error"] is None
    assert completed(tmp_path / "run", cfg) == read_summary(tmp_path / "run") == summary
    assert completed(tmp_path / "run") == summary  # (the list launcher's question: no settings)
    capsys.readouterr()
    assert run(cfg, tmp_path / "run") == summary
    assert "already completed; skipping" in capsys.readouterr().out
    with pytest.raises(RunRefused, match="holds a completed run of other settings"):
        completed(tmp_path / "run", settings(data, tmp_path / "cache", "policy.tau=0.01"))
    (tmp_path / "run" / "policy.pt").unlink()  # the run's product gone: not completed, finished again
    assert completed(tmp_path / "run", cfg) is None


def test_a_composed_config_and_its_typed_object_run_the_same(data, tmp_path):
    a = run(compose([*TINY, f"dataset.path={data}", f"cvae_cache_dir={tmp_path / 'cache-a'}"]),
            tmp_path / "a")
    b = run(typed(compose([*TINY, f"dataset.path={data}", f"cvae_cache_dir={tmp_path / 'cache-b'}"])),
            tmp_path / "b")
    assert a["settings_digest"] == b["settings_digest"] and a["cvae_key"] == b["cvae_key"]
    log = "train_log.jsonl"
    assert (tmp_path / "a" / log).read_bytes() == (tmp_path / "b" / log).read_bytes()


# ---- the leaks
# ----------------------------------------------------------------------------------------------
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc, where no folder can be made")
def test_a_cvae_cache_folder_that_cannot_be_made_is_one_line_exit_2_and_nothing_left(data, tmp_path,
                                                                                      plas_env):
    run_dir = tmp_path / "run"
    proc = subprocess.run([*PLAS, *TINY, f"dataset.path={data}", "cvae_cache_dir=/proc/plas-cache",
                           f"hydra.run.dir={run_dir}"], env=plas_env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2, proc.stderr[-3000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("plas: error: setting 'cvae_cache_dir' (/proc/plas-cache)")
    assert "Traceback" not in proc.stderr
    assert not run_dir.exists() and not Path("/proc/plas-cache").exists()


def test_a_cache_lock_made_a_directory_is_refused_in_one_line_before_anything_is_written(data, tmp_path):
    cfg = settings(data, tmp_path / "cache")
    run(cfg, tmp_path / "first")
    [lock] = (tmp_path / "cache").glob("cvae-*.lock")
    lock.unlink()
    lock.mkdir()
    with pytest.raises(RunRefused) as e:
        run(cfg, tmp_path / "second")
    assert "\n" not in str(e.value) and str(lock) in str(e.value) and "is a directory" in str(e.value)
    assert not (tmp_path / "second" / "summary.json").exists()


def test_checkpoints_made_a_plain_file_is_set_aside_and_the_run_finished(data, tmp_path, capsys):
    cfg = settings(data, tmp_path / "cache")
    reference = run(cfg, tmp_path / "run")
    weights = torch.load(tmp_path / "run" / "checkpoints" / "final_policy.pt", weights_only=True)
    shutil.rmtree(tmp_path / "run" / "checkpoints")
    (tmp_path / "run" / "checkpoints").write_text("not a folder")
    (tmp_path / "run" / "policy.pt").unlink()  # (else the run is completed, and skipped)
    capsys.readouterr()
    summary = run(cfg, tmp_path / "run")
    assert summary["status"] == "completed" and read_summary(tmp_path / "run")["status"] == "completed"
    assert "checkpoints: not a directory; set aside (kept as checkpoints.damaged)" in capsys.readouterr().out
    assert (tmp_path / "run" / "checkpoints.damaged").read_text() == "not a folder"
    again = torch.load(tmp_path / "run" / "checkpoints" / "final_policy.pt", weights_only=True)
    assert all(torch.equal(weights[k], again[k]) for k in weights)
    assert summary["cvae_key"] == reference["cvae_key"]


def test_a_killed_writers_temporary_baseline_file_is_removed_at_the_next_start(data, tmp_path):
    cache = tmp_path / "cache"
    evaluated = ["dataset.env_id=Hopper-v5", "dataset.max_episode_steps=10", "eval.episodes=1",
                 "eval.every=20"]
    cfg = settings(data, cache, *evaluated)
    run(cfg, tmp_path / "first")
    [baseline] = cache.glob("cvae-*.baseline.json")
    left = cache / f".{baseline.name}.k1ll3d.tmp"  # what atomic_write_bytes leaves when SIGKILLed mid-write
    left.write_bytes(b'{"half')
    # another key's: not this run's to remove
    other = cache / ".cvae-0123456789abcdef0123.baseline.json.x.tmp"
    other.write_bytes(b"")
    assert run(cfg, tmp_path / "second")["decoder_baseline"]["reused"] is True
    assert not left.exists() and other.exists()
    assert not [p for p in cache.iterdir() if p.name.endswith(".tmp") and p != other]


def test_cuda_named_where_there_is_none_is_a_setting_error(data, tmp_path):
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    with pytest.raises(SettingError, match="setting 'device'"):
        run(settings(data, tmp_path / "cache", "device=cuda"), tmp_path / "run")
    assert not (tmp_path / "run" / "summary.json").exists()
    assert os.listdir(tmp_path / "run") == []  # (the hold made the folder; the command removes it)
