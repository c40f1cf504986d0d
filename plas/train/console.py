"""A run's console output kept in its run directory (`console.log`): stdout, stderr and logging records, as a
terminal would end up showing them, also where no terminal is watching (jobs of a joblib or submitit
launcher).

Python-level, not file-descriptor-level: it sees what Python code prints (the run's lines, tqdm's progress
bars, warnings, logging), not what native libraries write to the descriptors themselves."""

from __future__ import annotations

import logging
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

PROGRESS_EVERY = 30.0  # seconds between the intermediate states of a progress bar that the file keeps
LOG_FORMAT = "[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"  # Hydra's job logging format


class ConsoleFile:
    """Appends text to files as lines: a line rewritten with carriage returns (a progress bar) is kept in its
    last state, plus one intermediate state every `every` seconds, so `tail -f` shows a long phase
    progressing."""

    def __init__(self, paths: list[Path], every: float = PROGRESS_EVERY):
        self.files = [open(p, "a", encoding="utf-8") for p in paths]
        self.every, self.lock, self.opened = every, threading.Lock(), time.monotonic()
        self.pending: dict[str, str] = {}  # per stream: the text after its last newline
        self.shown: dict[str, float] = {}  # per stream: when a state was last kept

    def _emit(self, line: str) -> None:
        for f in list(self.files):
            try:
                f.write(line + "\n")
                f.flush()
            except OSError:  # a full disk: the file stops here, the console goes on (and says what failed)
                self.files.remove(f)
                try:
                    f.close()
                except OSError:
                    pass

    @staticmethod
    def _last_state(text: str) -> str:
        states = [s for s in text.split("\r") if s.strip()]
        return states[-1].rstrip() if states else ""

    def write(self, stream: str, text: str) -> None:
        with self.lock:
            *lines, rest = (self.pending.get(stream, "") + text).split("\n")
            for line in lines:
                self._emit(self._last_state(line) if "\r" in line else line)
            # a bar being redrawn: keep the state being drawn, note a finished one now and then
            if "\r" in rest:
                *done, drawing = rest.split("\r")
                now = time.monotonic()
                due = now - self.shown.get(stream, self.opened) >= self.every
                if due and self._last_state("\r".join(done)):
                    self._emit(self._last_state("\r".join(done)))
                    self.shown[stream] = now
                rest = "\r" + drawing
            self.pending[stream] = rest

    def close(self) -> None:
        with self.lock:
            for rest in self.pending.values():
                if self._last_state(rest):
                    self._emit(self._last_state(rest))
            self.pending.clear()
            for f in self.files:
                f.close()


class Tee:
    """A text stream that writes to `stream` and to a ConsoleFile; everything else (fileno, isatty, encoding,
    ...) is the stream's, so progress bars size themselves to the terminal as before."""

    def __init__(self, stream, sink: ConsoleFile, name: str):
        self.stream, self.sink, self.name = stream, sink, name

    def write(self, text: str) -> int:
        self.sink.write(self.name, text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()

    def __getattr__(self, name: str):
        return getattr(self.stream, name)


class SinkHandler(logging.Handler):
    """Logging records into the ConsoleFile (the console handler Hydra made holds the original stream)."""

    def __init__(self, sink: ConsoleFile):
        super().__init__()
        self.sink = sink
        self.setFormatter(logging.Formatter(LOG_FORMAT))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.sink.write("logging", self.format(record) + "\n")
        except Exception:
            self.handleError(record)


@contextmanager
def console_log(paths: list[Path]) -> Iterator[None]:
    """For the block, stdout, stderr and the root logger's records also go to each of `paths` (appended)."""
    sink = ConsoleFile([Path(p) for p in paths])
    handler = SinkHandler(sink)
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = Tee(sys.stdout, sink, "stdout"), Tee(sys.stderr, sink, "stderr")
    logging.getLogger().addHandler(handler)
    try:
        yield
    except Exception:  # the traceback the launcher prints after the job, once it has left the block
        sink.write("stderr", traceback.format_exc())
        raise
    finally:
        logging.getLogger().removeHandler(handler)
        sys.stdout, sys.stderr = saved
        sink.close()
