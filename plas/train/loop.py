"""The one training loop: step, and at the configured intervals log, check for divergence, evaluate and
checkpoint. Both phases of a run and the batched trainer go through it; the updates themselves do no I/O."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tqdm import tqdm


class Diverged(RuntimeError):
    """A logged loss became NaN or inf: the run ends with status `diverged`."""


class Pruned(Exception):
    """Raised by an on_eval hook (an Optuna trial's pruner) to stop the run early: status `pruned`."""

    def __init__(self, step: int, message: str):
        super().__init__(message)
        self.step = step


def to_floats(metrics: dict[str, torch.Tensor]) -> dict[str, float]:
    """Detached scalar tensors -> floats, with one host sync for all of them."""
    values = torch.stack(list(metrics.values())).tolist()
    return dict(zip(metrics.keys(), values, strict=True))


def check_finite(phase: str, step: int, values: dict[str, float]) -> None:
    if not all(math.isfinite(v) for v in values.values()):
        raise Diverged(f"{phase} phase diverged at step {step}: {values}")


def train_loop(phase: str, update: Callable[[], dict[str, torch.Tensor]], *, steps: int, start_step: int,
               log_every: int, checkpoint_every: int, on_log: Callable[[int, dict[str, torch.Tensor]], str],
               save: Callable[[int], None] | None = None,
               on_step: Callable[[int], str | None] | None = None) -> None:
    """Run `update()` for steps start_step + 1 .. steps.

    on_log(step, metrics) runs every `log_every` steps and at the last one; it writes the log and returns the
    progress bar's text (it raises Diverged to stop). on_step(step) runs after every step (evaluation: it
    returns text for the bar when it evaluated, and may raise Pruned). save(step) checkpoints every
    `checkpoint_every` steps before the last (the caller saves the final state itself).
    """
    bar = tqdm(total=steps, initial=start_step, desc=f"{phase:>6}", unit="step", mininterval=1.0,
               dynamic_ncols=True)
    latest = ""
    try:
        for step in range(start_step + 1, steps + 1):
            metrics = update()
            logged = step % log_every == 0 or step == steps
            if logged:
                latest = on_log(step, metrics)
            extra = on_step(step) if on_step else None
            if extra:
                latest = f"{latest} {extra}"
            if logged or extra:
                bar.set_postfix_str(latest, refresh=False)
            if save is not None and step % checkpoint_every == 0 and step < steps:
                save(step)
            bar.update(1)
    finally:
        bar.close()
