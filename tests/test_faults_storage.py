"""Issue 14, class 7 (disks and permissions), made for real where this machine allows: a full file system (a
small tmpfs; root only, else skipped) and a file-size limit (RLIMIT_FSIZE, everywhere: writes then fail with
EFBIG as on a full disk); read-only directories (a tmpfs remounted read-only as root, chmod otherwise); the
user's umask; another job holding a CVAE's lock. Checked: one line naming the file, exit code 2, no traceback,
no half-written file that a later run accepts, and the later run equal to an uninterrupted one."""

import errno
import fcntl
import os
import resource
import shutil
import signal
import stat

import pytest
from fault_helpers import (
    STEPS,
    Job,
    assert_no_traceback,
    assert_same_run,
    can_mount,
    error_line,
    fault_data,
    fault_env,
    log_rows,
    reference_run,
    remount,
    run,
    summary,
    tmpfs,
)

from plas.config import SettingError, check_overrides, compose, settings_digest
from plas.utils import atomic_write_bytes, storage_problem

RESUME_HINT = "; free some space and run the same command again (it resumes from the last checkpoint)"


def files_under(folder) -> list:
    return sorted(p for p in folder.rglob("*") if p.is_file())


@pytest.mark.skipif(not can_mount(), reason="mounting a small tmpfs needs root")
def test_a_full_disk_under_the_run_directory_is_one_line_and_the_same_command_then_resumes(
        tmp_path, tmp_path_factory, plas_env):
    data, reference, env = fault_data(tmp_path_factory), reference_run(tmp_path_factory), fault_env(plas_env)
    # room for the logs, not for the policy's checkpoint (100 kB)
    with tmpfs(tmp_path / "small", "64k") as fs:
        run_dir = fs / "run"
        args = [*STEPS, f"dataset.path={data}", f"hydra.run.dir={run_dir}"]
        job = run(args, env, tmp_path / "1")
        assert job.proc.returncode == 2
        assert_no_traceback(job)
        path = run_dir / "checkpoints" / "policy.pt"
        assert error_line(job) == f"plas: error: {path}: No space left on device{RESUME_HINT}"
        assert not path.exists() and not [p for p in files_under(fs) if p.name.endswith(".tmp")]
        assert summary(run_dir)["status"] in ("failed", "running")
        remount(fs, "size=8m")  # space freed
        job = run(args, env, tmp_path / "2")
        assert job.proc.returncode == 0, job.stderr[-3000:]
        assert_same_run(run_dir, reference / "run")


@pytest.mark.slow  # a real run under RLIMIT_FSIZE; the failed-write test below stays in the default run
def test_a_file_size_limit_while_caching_the_cvae_leaves_no_partial_file_and_the_next_run_trains_it(
        tmp_path, tmp_path_factory, plas_env):
    """RLIMIT_FSIZE below the CVAE's checkpoint (60 kB): its first save fails with EFBIG, as on a full
    disk."""
    data, reference, env = fault_data(tmp_path_factory), reference_run(tmp_path_factory), fault_env(plas_env)
    run_dir, cache = tmp_path / "run", tmp_path / "cvae_cache"
    args = [*STEPS, f"dataset.path={data}", f"hydra.run.dir={run_dir}"]
    job = run(args, env, tmp_path / "1",
              preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (40_000, 40_000)))
    assert job.proc.returncode == 2
    assert_no_traceback(job)
    lock = next(cache.glob("cvae-*.lock"))
    partial = cache / lock.name.replace(".lock", ".partial.pt")
    assert error_line(job) == f"plas: error: {partial}: File too large{RESUME_HINT}"
    # no partial, no cached CVAE, no temporary file
    assert [p.name for p in files_under(cache)] == [lock.name]
    assert summary(run_dir)["status"] == "failed"
    job = run(args, env, tmp_path / "2")
    assert job.proc.returncode == 0, job.stderr[-3000:]
    assert_same_run(run_dir, reference / "run")


def test_a_file_size_limit_while_hydra_writes_the_run_record_is_one_line_naming_the_run_and_leaves_nothing(
        tmp_path, tmp_path_factory, plas_env):
    """Hydra writes .hydra/config.yaml (1.3 kB) through an open file: the EFBIG names no file."""
    run_dir = tmp_path / "outputs" / "runs" / "run"
    job = run([*STEPS, f"dataset.path={fault_data(tmp_path_factory)}", f"hydra.run.dir={run_dir}"],
              fault_env(plas_env), tmp_path / "out",
              preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000)))
    assert job.proc.returncode == 2
    assert_no_traceback(job)
    assert (
        error_line(job)
        == f"plas: error: cannot write the run directory (hydra.run.dir): {run_dir}: File too large"
    )
    assert not (tmp_path / "outputs").exists()  # not the half-written record, nor the folders made for it


@pytest.fixture
def read_only_place(tmp_path):
    """(folder, make_read_only(bool)): a tmpfs remounted read-only as root; a folder chmod-ed otherwise."""
    if can_mount():
        with tmpfs(tmp_path / "ro", "4m") as fs:
            yield fs, lambda ro: remount(fs, "ro" if ro else "rw")
        return
    if os.geteuid() == 0:
        pytest.skip("root ignores permission bits and cannot mount here")
    folder = tmp_path / "ro"
    folder.mkdir()

    def make(ro: bool) -> None:
        for p in [folder, *folder.rglob("*")]:
            mode = p.stat().st_mode
            p.chmod(mode & ~0o222 if ro else mode | stat.S_IWUSR)
    yield folder, make
    make(False)


def test_a_read_only_cache_holding_the_cvae_is_used_and_a_read_only_place_is_one_line(
        tmp_path, tmp_path_factory, plas_env, read_only_place):
    data, reference = fault_data(tmp_path_factory), reference_run(tmp_path_factory)
    fs, make_read_only = read_only_place
    cache = fs / "cache"
    shutil.copytree(reference / "cache", cache)
    env = fault_env({**plas_env, "PLAS_CVAE_CACHE": str(cache)})
    args = [*STEPS, f"dataset.path={data}", "policy.steps=30", "policy.max_latent_action=1"]
    lock = next(cache.glob("cvae-*.lock"))
    # the cache with its lock file (opened read-only), without one (it cannot be made), without the CVAE
    for case, remove in (("with-lock", None), ("no-lock", lock), ("no-cvae", lock.with_suffix(".pt"))):
        make_read_only(False)
        if remove is not None:
            remove.unlink()
        make_read_only(True)
        job = run([*args, f"hydra.run.dir={tmp_path / case}"], env, tmp_path / "out" / case)
        assert_no_traceback(job)
        if remove != lock.with_suffix(".pt"):
            assert job.proc.returncode == 0, (case, job.stderr[-3000:])
            assert "reusing cached CVAE" in job.stdout and summary(tmp_path / case)["cvae_reused"] is True, (
                case
            )
        else:  # refused before the run writes anything
            assert job.proc.returncode == 2
            assert error_line(job) == (
                f"plas: error: setting 'cvae_cache_dir' ({cache}): {cache} is not writable, "
                "and it does not hold this run's CVAE"
            )
            assert not (tmp_path / case).exists()
    before = files_under(fs)
    job = run([*args, f"hydra.run.dir={fs / 'runs' / 'r1'}"], env, tmp_path / "out" / "run-dir")
    assert job.proc.returncode == 2
    why = "Read-only file system" if can_mount() else "Permission denied"
    line = error_line(job)
    assert line.startswith("plas: error: cannot write the run directory (hydra.run.dir): ") and line.endswith(
        why
    )
    assert files_under(fs) == before


def test_files_honour_the_umask_so_that_a_group_shares_a_cache(tmp_path, tmp_path_factory):
    """The reference run ran with umask 002: every file it and its CVAE cache made is group-writable."""
    reference = reference_run(tmp_path_factory)
    made = files_under(reference / "run") + files_under(reference / "cache")
    names = {p.name for p in made}
    assert {"summary.json", "train_log.jsonl", "policy.pt", "final_policy.pt", "config.yaml"} <= names
    assert any(n.endswith(".lock") for n in names) and any(
        n.startswith("cvae-") and n.endswith(".pt") for n in names
    )
    assert [p for p in made if p.stat().st_mode & 0o777 != 0o664] == []
    old = os.umask(0o027)
    try:
        atomic_write_bytes(tmp_path / "x.bin", lambda f: f.write(b"x"))
    finally:
        os.umask(old)
    assert (tmp_path / "x.bin").stat().st_mode & 0o777 == 0o640


# waits out a real lock timeout; tests/test_wrong_run.py's lock test stays in the default run
@pytest.mark.slow
def test_waiting_for_another_jobs_cvae_lock_is_said_with_a_timeout_and_ctrl_c_stops_it(
        tmp_path, tmp_path_factory, plas_env):
    data, reference = fault_data(tmp_path_factory), reference_run(tmp_path_factory)
    cache = tmp_path / "cache"
    shutil.copytree(reference / "cache", cache)
    env = fault_env({**plas_env, "PLAS_CVAE_CACHE": str(cache)})
    args = [*STEPS, f"dataset.path={data}", "policy.steps=30"]
    lock = next(cache.glob("cvae-*.lock"))
    with open(lock) as held:
        fcntl.flock(held.fileno(), fcntl.LOCK_EX)  # another job training that CVAE
        job = run(
            [*args, "cvae_lock_timeout=1.5", f"hydra.run.dir={tmp_path / 'a'}"], env, tmp_path / "a-out"
        )
        assert job.proc.returncode == 2
        assert_no_traceback(job)
        assert (
            f"[plas] CVAE phase: another job holds {lock} (it is training this CVAE); waiting at most 1.5 s "
            "(setting cvae_lock_timeout)"
        ) in job.stdout
        assert error_line(job) == (
            f"plas: error: {lock}: still held by another job after 1.5 s (it is training "
            "this CVAE; raise setting cvae_lock_timeout, or null to wait as long as it takes)"
        )

        waiting = "waiting as long as it takes"
        job = Job([*args, f"hydra.run.dir={tmp_path / 'b'}"], env, tmp_path / "b-out")
        job.wait_for(lambda: waiting in job.stdout, "the waiting line")
        assert job.kill(signal.SIGINT) == 130
        assert_no_traceback(job)
        assert (
            job.stderr.strip()
            .splitlines()[-1]
            .startswith("plas: interrupted by SIGINT; to resume, run the same")
        )
        assert summary(tmp_path / "b")["status"] == "interrupted"

        job = Job([*args, f"hydra.run.dir={tmp_path / 'c'}"], env, tmp_path / "c-out")
        job.wait_for(lambda: waiting in job.stdout, "the waiting line")
        fcntl.flock(held.fileno(), fcntl.LOCK_UN)  # the other job is done
    assert job.wait() == 0, job.stderr[-3000:]
    assert "the other job released the lock after" in job.stdout and "reusing cached CVAE" in job.stdout
    assert log_rows(tmp_path / "c")[-1]["step"] == 30


def test_cvae_lock_timeout_is_checked_and_changes_no_digest():
    with pytest.raises(SettingError, match="setting 'cvae_lock_timeout' must be null or > 0"):
        check_overrides(["cvae_lock_timeout=0"])
    assert settings_digest(compose(["cvae_lock_timeout=60"])) == settings_digest(compose([]))


def test_a_failed_write_names_its_file_and_leaves_no_temporary_file(tmp_path):
    def full(f):  # what torch.save does on a full disk: a RuntimeError from the OSError of its write
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError:
            raise RuntimeError("unexpected pos 704 vs 598") from None

    with pytest.raises(OSError) as e:
        atomic_write_bytes(tmp_path / "c.pt", full)
    assert storage_problem(e.value) == f"{tmp_path / 'c.pt'}: No space left on device{RESUME_HINT}"
    assert list(tmp_path.iterdir()) == []
    assert storage_problem(ValueError("x")) is None
