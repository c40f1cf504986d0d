"""Hydra's own errors (an unknown group option, a config file's bad key, an override Hydra cannot apply, a run
directory it cannot make) in the commands' one-line form: `PROG: error: ...`, exit code 2."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path

from hydra.errors import HydraException
from hydra.experimental.callback import Callback
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from plas.cli import fail
from plas.config import composition_error


class _Composing:
    """From a command starting until its config is composed and the job (or the sweep) starts, Hydra raises
    its errors (HYDRA_FULL_ERROR) instead of printing them its own way, so that `run_app` reports them in one
    line: also those of making the run directory (hydra.run.dir an unresolvable interpolation, a file,
    unwritable). From then on Hydra reports errors as usual (a job's own failure keeps its traceback)."""

    VAR = "HYDRA_FULL_ERROR"

    def __init__(self) -> None:
        self.active, self.saved = False, None
        # the topmost folder of hydra.run.dir that did not exist at the start
        self.made_from: Path | None = None
        # hydra.run.dir, where it did not exist at the start (this command makes it)
        self.run_dir: Path | None = None

    def __enter__(self) -> _Composing:
        self.active, self.saved = True, os.environ.get(self.VAR)
        os.environ[self.VAR] = "1"
        return self

    def done(self) -> None:
        if self.active:
            self.active = False
            if self.saved is None:
                os.environ.pop(self.VAR, None)
            else:
                os.environ[self.VAR] = self.saved

    def __exit__(self, *exc) -> None:
        self.done()


COMPOSING = _Composing()


def remove_made_folders(run_dir: Path) -> None:
    """After a refused run's directory is removed: the folders above it that this command made (for
    outputs/runs/<dataset>/<time>, outputs/ and outputs/runs/ on a first run), where they are empty."""
    top = COMPOSING.made_from
    folder = run_dir.absolute().parent
    if top is None or not folder.is_relative_to(top):
        return
    while folder.is_relative_to(top):
        try:
            folder.rmdir()  # only if empty: another process may have put its run there meanwhile
        except OSError:
            return
        folder = folder.parent


class ComposingDone(Callback):
    """The Hydra callback (conf/*.yaml: hydra.callbacks) that ends `COMPOSING` when the job or the sweep
    starts: a single run's job once its run directory is made (Hydra calls on_job_start after making it), a
    sweep before its first job (whose errors the launcher records)."""

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        # Before Hydra makes the run directory (and its missing parents): which of them this command makes.
        try:
            folder = Path(str(config.hydra.run.dir)).absolute()
        except OmegaConfBaseException:
            return  # (Hydra reports the interpolation error itself, in one line)
        COMPOSING.run_dir = None if folder.exists() else folder
        while not folder.parent.exists():
            folder = folder.parent
        COMPOSING.made_from = None if folder.exists() else folder

    def on_job_start(self, config: DictConfig, **kwargs) -> None:
        COMPOSING.done()

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        COMPOSING.done()



def _discard_run_dir() -> None:
    """The run directory this command made and could not write its .hydra/ record into (a full disk, a file
    size limit) is removed, with the folders above it that it made: nothing half-written is left."""
    if COMPOSING.run_dir is not None and COMPOSING.run_dir.is_dir():
        shutil.rmtree(COMPOSING.run_dir, ignore_errors=True)
        remove_made_folders(COMPOSING.run_dir)


def run_app(prog: str, app: Callable[[], object], settings: Sequence[str] | None = None,
            listed_in: str = "") -> None:
    """Run a Hydra app; what Hydra raises before its job starts ends the command in one line. `settings` and
    `listed_in`: the keys an unknown key is matched against, and where they are listed (default: the schema's,
    python -m plas.config)."""
    with COMPOSING:
        try:
            app()
        except (HydraException, OmegaConfBaseException, OSError) as e:
            if COMPOSING.saved == "1" or not COMPOSING.active:  # asked for Hydra's full error, or a job's own
                raise
            if isinstance(e, OSError) and not isinstance(e, HydraException):  # (a missing config is both)
                # making the run directory or writing its .hydra/ record
                # (Hydra writes .hydra/*.yaml through open files: such an error names no file)
                where = e.filename or COMPOSING.run_dir or "?"
                _discard_run_dir()
                fail(prog, f"cannot write the run directory (hydra.run.dir): {where}: {e.strerror or e}")
            fail(prog, composition_error(e, settings, listed_in))
