"""The plumbing that needs only the standard library (and Hydra for the launch directory): paths from the
settings, atomic file writes, locks, storage errors in one line, masking secrets in what is written. The
commands import it before anything heavy (plas.utils adds seeding, the device and subnormal floats, which need
torch, and re-exports these names)."""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import socket
import tempfile
import time
from contextlib import contextmanager
from importlib.util import find_spec
from pathlib import Path

from hydra.utils import to_absolute_path

PKG = "pkg://"


def resolve_path(path) -> Path:
    """A path from the settings: relative ones are taken from the directory the command was launched in
    (Hydra's original cwd inside an app, the current directory elsewhere); `~` and `~user` are expanded
    first. `pkg://PACKAGE/FILE` (Hydra's spelling for a package's files) is a file shipped inside an installed
    package, e.g. the quickstart's dataset, `pkg://plas/data/shipped/hopper-quickstart-replay-40k.hdf5`."""
    if str(path).startswith(PKG):
        package, _, rest = str(path)[len(PKG):].partition("/")
        spec = find_spec(package) if package.isidentifier() else None
        if spec is None or not spec.submodule_search_locations:
            return Path(str(path))  # no such package: a path that is not found, named as it was given
        return Path(next(iter(spec.submodule_search_locations))) / rest
    path = Path(str(path)).expanduser()
    try:
        return Path(to_absolute_path(str(path)))
    except ValueError:  # outside a Hydra app (tests, scripts)
        return path.resolve()


def unwritable(directory: Path) -> str | None:
    """Why files cannot be made in `directory`, or None when they can: the nearest folder on its path that
    exists must be a directory that this process may write into, and a missing one must be makeable (tried:
    a folder under /proc, say, passes the permission check and still cannot be made; what the try made is
    removed again, deepest first)."""
    directory = Path(directory)
    for p in (directory, *directory.parents):
        if p.exists() or p.is_symlink():
            if not p.is_dir():
                return f"{p} is not a directory"
            if not os.access(p, os.W_OK | os.X_OK):
                return f"{p} is not writable"
            break
    made = [p for p in (directory, *directory.parents) if not (p.exists() or p.is_symlink())]
    if not made:
        return None
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"{directory} cannot be made ({e.strerror or e})"
    finally:
        for p in made:
            try:
                p.rmdir()
            except OSError:
                pass
    return None


# what a full disk, a quota, a read-only or forbidden place or a file-size limit make a write fail with
STORAGE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG)


def _os_error(e: BaseException) -> OSError | None:
    """The OSError behind an exception (torch.save turns a failed write into a RuntimeError whose context is
    the OSError)."""
    seen = 0
    while e is not None and seen < 8:
        if isinstance(e, OSError):
            return e
        e, seen = e.__cause__ or e.__context__, seen + 1
    return None


def current_umask() -> int:
    try:
        with open("/proc/self/status") as f:
            return next(int(line.split()[1], 8) for line in f if line.startswith("Umask:"))
    except (OSError, StopIteration, ValueError):
        mask = os.umask(0o022)
        os.umask(mask)
        return mask


def atomic_write_bytes(path: Path, write, previous: Path | None = None) -> None:
    """Write through a temporary file in the same folder, then rename: readers never see half a file. With
    `previous`, the file being replaced is kept under that name (a kill between the two renames leaves the
    previous file, never none). The file gets the permissions any new file gets (0666 less the umask: a
    group's shared cache works), and a write that fails for want of space or permission raises an OSError that
    names `path`, leaving no temporary file (one left by a killed process is removed by
    `remove_stale_tmp`)."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.fchmod(fd, 0o666 & ~current_umask())  # mkstemp makes 0600 files
        with os.fdopen(fd, "w+b") as f:  # h5py reads back what it writes
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if previous is not None and path.is_file():
            os.replace(path, previous)
        os.replace(tmp, path)
    except BaseException as e:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        cause = _os_error(e) if isinstance(e, Exception) else None  # (not an Interrupted)
        if cause is not None and cause.errno in STORAGE_ERRNOS:
            raise OSError(cause.errno, cause.strerror, str(path)) from e
        raise


def remove_stale_tmp(folder: Path, names: list[str] | None = None) -> None:
    """Remove the temporary files that `atomic_write_bytes` left in `folder` when a process was killed while
    writing (of the files `names` only, else all). Only where no other process may be writing those files:
    the caller holds the folder (a run directory) or the files' lock (a cache entry)."""
    patterns = [f".{n}.*.tmp" for n in names] if names is not None else [".*.tmp"]
    for pattern in patterns:
        for tmp in Path(folder).glob(pattern):
            try:
                tmp.unlink()
            except OSError:  # a read-only place, or gone already
                pass


def atomic_write_json(obj, path: Path) -> None:
    atomic_write_bytes(path, lambda f: f.write((json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()))


class LockTimeout(TimeoutError):
    """Another process held a lock longer than the caller would wait."""


def _open_lock(path: Path):
    """The lock file opened for flock: created where the folder is writable; a lock file that exists but is
    not writable (a read-only cache, another user's file) is opened read-only (flock works on it); None where
    none exists and none can be made (a read-only place, where nothing can be written to race on)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return open(path, "a+")
    except OSError as e:
        if e.errno not in STORAGE_ERRNOS:
            raise
    try:
        return open(path)
    except OSError:
        return None


@contextmanager
def file_lock(path: Path, timeout: float | None = None, on_wait=None):
    """An exclusive advisory lock (flock) held for the block: parallel jobs on one machine or a shared file
    system with flock support take turns. Yields whether the lock is held (False in a read-only place without
    the lock file). When another process holds it: on_wait() is called once, then the block waits, at most
    `timeout` seconds (None: as long as it takes) before LockTimeout."""
    path = Path(path)
    f = _open_lock(path)
    if f is None:
        yield False
        return
    with f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if on_wait is not None:
                on_wait()
            if timeout is None:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            else:
                _wait_for(f, path, timeout)
        try:
            yield True
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _wait_for(f, path: Path, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            left = deadline - time.monotonic()
            if left <= 0:
                raise LockTimeout(errno.ETIMEDOUT, f"still held by another process after {timeout:g} s",
                                  str(path)) from None
            time.sleep(min(0.2, left))


def storage_problem(e: BaseException) -> str | None:
    """The one line for a write that failed for want of space or permission, or a lock not obtained in time
    (`FILE: REASON`); None for any other error."""
    cause = _os_error(e)
    if cause is None or not (isinstance(cause, LockTimeout) or cause.errno in STORAGE_ERRNOS):
        return None
    where = f"{cause.filename}: " if cause.filename else ""
    hint = ("; free some space and run the same command again (it resumes from the last checkpoint)"
            if cause.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG) else "")
    return f"{where}{cause.strerror}{hint}"


class Busy(Exception):
    """Another process holds the lock; str() says who (pid and host, as the holder wrote them)."""


@contextmanager
def exclusive_lock(path: Path):
    """Hold `path` (an flock) for the block, or raise Busy at once. The file names its holder and is removed
    when the block ends."""
    path = Path(path)
    while True:
        f = open(path, "a+")
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip()
            f.close()
            raise Busy(holder or "another process") from None
        # The previous holder removes the file when it is done: if it did so between our open and our lock,
        # we hold a file that no longer has the name, so take the one that has it now.
        try:
            if os.stat(path).st_ino == os.fstat(f.fileno()).st_ino:
                break
        except FileNotFoundError:
            pass
        f.close()
    try:
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
        f.flush()
        yield
    finally:
        path.unlink(missing_ok=True)  # while still held, so that nobody locks the removed file
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        f.close()


def is_locked(path: Path) -> bool:
    """Whether another process holds `path` (an exclusive_lock) right now."""
    try:
        with open(path) as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    except OSError:
        return False
    return False


def first_line(e: BaseException, default: str | None = None) -> str:
    """An exception's message cut to its first non-empty line (for a one-line refusal); without one,
    `default`, or the exception's type name."""
    text = str(e).strip()
    return text.splitlines()[0] if text else default or type(e).__name__


# The password of a URL (scheme://user:password@host...): what mask_secrets hides.
_URL_PASSWORD = re.compile(r"(?P<head>\b[a-zA-Z][a-zA-Z0-9+.-]*://[^:/@\s'\"]*:)(?P<password>[^\s'\"]+)(?=@)")
MASK = "***"


def mask_secrets(text: str) -> str:
    """`text` with every URL's password replaced by ***, for anything that is printed, logged or written
    (storage URLs: postgresql://plas:***@db-host/optuna)."""
    return _URL_PASSWORD.sub(lambda m: m.group("head") + MASK, text)
