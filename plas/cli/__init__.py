"""The console scripts (`plas`, `plas-batched`, `plas-sweep`, `plas-collect`, `plas-eval`) and their one error
form."""

from __future__ import annotations

import sys
from typing import NoReturn

DIVERGED_EXIT = 3  # the exit code of a command whose run (or a member of it) diverged: status `diverged`


def fail(prog: str, message: str) -> NoReturn:
    """A refusal: one line `PROG: error: MESSAGE` on stderr and exit code 2 (as argparse does)."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    sys.exit(2)
