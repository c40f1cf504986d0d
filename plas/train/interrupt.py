"""Ctrl-C (SIGINT), SIGTERM and SIGHUP: a run stops at the end of the training step it is in, checkpoints that
step, ends with status `interrupted`, and the command says how to resume and exits with 128 + the signal's
number (130, 143, 129).

The console scripts install the handler (`handling()`). Inside the training loop (`deferred()`) a first signal
only asks to stop: the loop finishes the step (its update, log row, evaluation), saves it and raises
`Interrupted` (`stop()`); a second signal there stops at once (the run resumes from its last checkpoint).
Anywhere else (loading data, waiting for a lock, evaluating the decoder baseline) the signal stops at once.
Once the run is stopping, one more signal is ignored while it writes its status; another ends the process.
"""

from __future__ import annotations

import shlex
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

# SIGHUP (the terminal closed, an ssh session dropped) stops a run as SIGTERM does, checkpointed, instead of
# killing it mid-step with its status left `running`; under nohup (SIGHUP ignored) it stays ignored.
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(KeyboardInterrupt):
    """The run was stopped by SIGINT or SIGTERM (a KeyboardInterrupt, so that code which handles Ctrl-C
    handles both). phase / step / resume_step: set by the training loop it stopped (the last completed step
    and the step a resumed run starts from); run_dir, dir_key and note: set by the command."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.phase: str | None = None
        self.step: int | None = None
        self.resume_step: int | None = None
        self.run_dir: Path | None = None
        self.dir_key: str | None = None  # the setting that names run_dir (hydra.run.dir, hydra.sweep.dir)
        # what else the command did about it (an Optuna search: the re-queued trial)
        self.note: str | None = None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    def where(self) -> str:
        """Where the run stopped and what it keeps, for the console and summary.json's `error`."""
        if self.phase is None or self.step is None:
            return f"interrupted by {self.name}"
        kept = (f"resumes from step {self.resume_step}" if self.resume_step
                else f"the {self.phase} phase starts again")
        if self.resume_step is not None and self.resume_step == self.step and self.step > 0:
            return f"interrupted by {self.name} after {self.phase} step {self.step} (checkpointed)"
        return f"interrupted by {self.name} after {self.phase} step {self.step} ({kept})"


class _State:
    def __init__(self) -> None:
        self.pending: int | None = None  # a signal the training loop has not acted on yet
        self.deferring = 0  # > 0 inside the training loop
        self.stopping = False  # Interrupted was raised: the run is writing its status


_state = _State()


def _handler(signum: int, frame) -> None:
    if _state.stopping:  # the run is writing its status: this signal waits; one more ends the process at once
        signal.signal(signum, signal.SIG_DFL)
        return
    if _state.deferring and _state.pending is None:
        _state.pending = signum
        return
    _state.stopping = True
    raise Interrupted(signum)


@contextmanager
def handling(extra: tuple[int, ...] = ()) -> Iterator[None]:
    """SIGINT and SIGTERM (and the `extra` signals: a submitit job's warning, plas.sweeps.submitit_job) raise
    Interrupted (or wait for the end of a training step) for the block."""
    global _state
    _state = _State()
    try:
        previous = {s: signal.signal(s, _handler) for s in (*SIGNALS, *extra)
                    if not (s == signal.SIGHUP and signal.getsignal(s) == signal.SIG_IGN)}
    except ValueError:  # not the main thread: leave the signals alone
        yield
        return
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextmanager
def deferred() -> Iterator[None]:
    """The training loop: a first signal waits for `requested()` / `stop()`; one still pending at the end of
    the block stops the run there."""
    _state.deferring += 1
    try:
        yield
    finally:
        _state.deferring -= 1
    if _state.pending is not None:
        stop()


def requested() -> bool:
    """Whether a signal asks the training loop to stop after this step."""
    return _state.pending is not None


def stop() -> None:
    """Raise the Interrupted of the pending signal."""
    signum, _state.pending, _state.stopping = _state.pending, None, True
    raise Interrupted(signum if signum is not None else signal.SIGINT)


def resume_line(name: str, command: list[str], e: Interrupted, dir_key: str | None = None) -> str:
    """The one line a command ends with: where the run stopped and the command that resumes it (the same
    command; with the run or sweep directory pinned by `dir_key`, e.g. hydra.run.dir, unless the command line
    names it, since by default the clock names it)."""
    args = list(command)
    if dir_key is not None and e.run_dir is not None and not any(a.startswith(f"{dir_key}=") for a in args):
        args.append(f"{dir_key}={Path(e.run_dir).resolve()}")
    note = f"; {e.note}" if e.note else ""
    return f"{name}: {e.where()}{note}; to resume, run the same command: {shlex.join(args)}"


def say_and_exit(line: str, e: Interrupted) -> None:
    """The command's last line, then exit 128 + the signal's number; a terminal that closed (SIGHUP) takes no
    line, which changes nothing of the exit."""
    try:
        print(line, file=sys.stderr, flush=True)
    except OSError:
        pass
    sys.exit(e.exit_code)
