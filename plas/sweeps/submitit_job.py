"""A multirun job that submitit runs (`hydra/launcher=slurm`, Hydra's submitit_slurm or submitit_local):
plas's own signal handling inside it.

submitit's job process installs its handlers before it calls the job: SIGTERM (Slurm's pre-emption, `scontrol
requeue`, `scancel`, the time limit) is only logged ("Bypassing signal SIGTERM"), so the run would train on
until Slurm kills it (KillWait later) with its summary left `running`; and submitit's warning signal (SIGUSR2,
sent `signal_delay_s` before the time limit, or by a pre-empting cluster) checkpoints the submission and
re-queues the job at once, from wherever the training is. Inside the job plas takes both over for the run:

- SIGTERM: the run stops at the end of the step in progress, checkpoints that step and writes `interrupted`
  (plas.train.interrupt); the job ends with the line that says how to resume (the sweep's own command) and
  exit code 143. Where Slurm re-queues the job (pre-emption, `scontrol requeue`), its next start resumes
  from that step.
- the warning: the same stop, then submitit's own handler does what it does (Hydra's launcher re-submits the
  same job; a time-out counts against max_num_timeout, past which the job is reported failed); the job's next
  start resumes from that step.
- once the run has ended (completed, or skipped as completed) a warning re-queues nothing.

Elsewhere (the basic or joblib launcher, a single run) nothing changes.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf

from plas.train import interrupt
from plas.train.interrupt import Interrupted

REQUEUE_HANDLER = "checkpoint_and_try_requeue"  # submitit's SignalHandler method for its warning signal


def submitit_warning() -> int | None:
    """submitit's warning signal where this process is a submitit job with submitit's handler on it, else
    None. (submitit's own choice: SIGUSR2, or SUBMITIT_PREEMPT_SIGNAL; read without importing submitit.)"""
    if not os.environ.get("SUBMITIT_EXECUTOR"):
        return None
    signum = getattr(signal, "SIG" + os.environ.get("SUBMITIT_PREEMPT_SIGNAL", "USR2"), None)
    if signum is None or getattr(signal.getsignal(signum), "__name__", "") != REQUEUE_HANDLER:
        return None
    return signum


def sweep_command(sweep_dir: Path) -> list[str]:
    """The command that started the sweep: `plas -m` with the overrides Hydra saved in its multirun.yaml (the
    job's own Hydra config where that file is missing)."""
    hc = HydraConfig.get()
    hydra_overrides, task_overrides = list(hc.overrides.hydra), list(hc.overrides.task)
    try:
        saved = OmegaConf.load(sweep_dir / "multirun.yaml").hydra.overrides
        hydra_overrides, task_overrides = list(saved.hydra), list(saved.task)
    except Exception:  # (unreadable: the job's own, which name its own values instead of the sweep's lists)
        pass
    return ["plas", "-m", *task_overrides, *(o for o in hydra_overrides if o != "hydra.mode=MULTIRUN")]


def _ended(signum: int, frame) -> None:
    print(f"[plas] {signal.Signals(signum).name} after the job's run ended: not re-queued", file=sys.stderr,
          flush=True)


@contextmanager
def submitit_signals() -> Iterator[None]:
    """The block (one multirun job) with plas's handling of SIGTERM and submitit's warning, where submitit
    runs it (module docstring); elsewhere the block as it is."""
    warning = submitit_warning()
    if warning is None:
        yield
        return
    requeue = signal.getsignal(warning)
    try:
        with interrupt.handling(extra=(warning,)):
            yield
    except Interrupted as e:
        sweep_dir = Path(str(HydraConfig.get().sweep.dir))
        line = interrupt.resume_line("plas", sweep_command(sweep_dir), e, "hydra.sweep.dir")
        if e.signum == warning:
            print(f"{line} (submitit re-queues the job: it resumes from there)", file=sys.stderr, flush=True)
            # submitit: the submission checkpointed (Hydra's launcher: the same job), scontrol requeue, exit;
            # a job timed out too many times raises instead (the launcher reports it failed)
            requeue(warning, None)
            return  # (submitit returns only in a task of rank > 0, which has nothing to re-queue)
        signal.signal(warning, _ended)  # stopping: a warning now re-queues nothing
        interrupt.say_and_exit(line, e)
    signal.signal(warning, _ended)
