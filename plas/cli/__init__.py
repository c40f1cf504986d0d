"""The console scripts (`plas`, `plas-batched`, `plas-sweep`, `plas-collect`, `plas-eval`) and their one error
form."""

from __future__ import annotations

import os
import sys
from typing import NoReturn

DIVERGED_EXIT = 3  # the exit code of a command whose run (or a member of it) diverged: status `diverged`


def fail(prog: str, message: str) -> NoReturn:
    """A refusal: one line `PROG: error: MESSAGE` on stderr and exit code 2 (as argparse does)."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    sys.exit(2)


SCRIPTS = ("plas", "plas-batched", "plas-sweep", "plas-collect", "plas-eval", "plas-bench")


def _interrupted_hook(kind, value, tb) -> None:
    """A Ctrl-C that no command handles (while Python still imports torch and Hydra, or in a command without
    its own handler): one line instead of a traceback. Python still exits as killed by the signal (130)."""
    if not issubclass(kind, KeyboardInterrupt):
        return sys.__excepthook__(kind, value, tb)
    print(f"\n{_prog()}: interrupted by {getattr(value, 'name', 'SIGINT')}", file=sys.stderr, flush=True)


def _prog() -> str:
    """The command's name: the console script's, or for `python -m plas.cli.eval` (say) the script it is."""
    name = os.path.basename(sys.argv[0])
    if name in SCRIPTS:
        return name
    module = os.path.splitext(name)[0]
    return f"plas-{module}" if f"plas-{module}" in SCRIPTS else "plas"


# Only when this process is one of the commands (`plas ...`, `python -m plas ...`, `python -m plas.cli.X`,
# where argv[0] is still "-m" while the packages are imported), never for a program that imports plas.cli.
if sys.excepthook is sys.__excepthook__ and (
        os.path.basename(sys.argv[0]) in SCRIPTS or sys.argv[0] == "-m"
        or sys.argv[0].endswith(os.path.join("plas", "__main__.py"))):
    sys.excepthook = _interrupted_hook
