"""How a run ends, decided in one place from the exception that ended it (never from its message): bad input,
interrupted, diverged, pruned, or crashed. The runner records the status in summary.json, and the commands
(`plas`, `plas-batched`, a sweep's job) act on the same decision."""

from __future__ import annotations

from dataclasses import dataclass

from plas.config import SettingError
from plas.data.transitions import DatasetError
from plas.files import UnsafeFile
from plas.train.interrupt import Interrupted
from plas.train.loop import Diverged, Pruned
from plas.train.run_dir import RunBusy, RunRefused
from plas.utils import storage_problem

# Refused before training: bad settings or data, a run directory or file that forbids running. One line each.
BAD_INPUT = (SettingError, DatasetError, RunRefused, UnsafeFile)


@dataclass(frozen=True)
class Ending:
    """status and error: what summary.json records (`diverged`, `pruned`, `interrupted`, `failed`). final: the
    run ends here with its summary and the command goes on (diverged, pruned); otherwise the exception passes
    on. refusal: for a bad input or a storage problem, the one line the command says (exit 2) instead of a
    traceback; None for a crash. busy: the run directory is another process's (left as it is)."""

    status: str
    error: str
    final: bool = False
    refusal: str | None = None
    busy: bool = False


def ending(e: BaseException) -> Ending:
    """The one decision: how the exception `e` ends a run."""
    if isinstance(e, (Diverged, Pruned)):
        return Ending("diverged" if isinstance(e, Diverged) else "pruned", str(e), final=True)
    if isinstance(e, Interrupted):
        return Ending("interrupted", e.where())
    if isinstance(e, KeyboardInterrupt):  # where no handler was installed (plas.train.interrupt)
        return Ending("interrupted", "interrupted (KeyboardInterrupt)")
    error = f"{type(e).__name__}: {e}"
    if isinstance(e, BAD_INPUT):
        return Ending("failed", error, refusal=str(e), busy=isinstance(e, RunBusy))
    # a full disk, a read-only place, a CVAE lock held too long: the file and the reason
    return Ending("failed", error, refusal=storage_problem(e) if isinstance(e, Exception) else None)
