"""The one training loop: step, and at the configured intervals log, check for divergence, evaluate and
checkpoint. Both phases of a run and the batched trainer go through it; the updates themselves do no I/O."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tqdm import tqdm

from plas.train import interrupt


class Diverged(RuntimeError):
    """A logged loss or a tensor of the training state became NaN or inf: the run ends with status
    `diverged`."""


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
    """The logged losses."""
    bad = [k for k, v in values.items() if not math.isfinite(v)]
    if bad:
        raise Diverged(f"{phase} phase diverged at step {step}: {', '.join(bad)} not finite "
                       f"({_show(values)})")


def _show(values: dict[str, float]) -> str:
    return ", ".join(f"{k}={v:.4g}" for k, v in values.items())


def nonfinite_flags(tensors: list[torch.Tensor]) -> torch.Tensor:
    """(len(tensors),) bools with no host sync, True where a tensor may hold a NaN or an inf: one sum per
    tensor, stacked, and one isfinite over the stack. A sum is NaN or inf when any value is, and otherwise
    only when the values are so large (~1e38) that they overflow float32 when added, which `first_nonfinite`
    tells apart. (Sums, since on CPU they run ~10x faster than torch._foreach_norm(ord=inf), and a 2-norm
    would overflow for values above ~1e19, which Adam's second moments may legitimately reach.)"""
    return ~torch.isfinite(torch.stack([t.sum(dtype=torch.float32) for t in tensors]))


def first_nonfinite(tensors: dict[str, torch.Tensor]) -> str | None:
    """The name of the first tensor that holds a NaN or an inf, else None: one host sync when every tensor
    is finite (the usual case), an exact per-tensor look only at those whose sum is not."""
    if not tensors:
        return None
    flags = nonfinite_flags(list(tensors.values()))
    if not bool(flags.any()):
        return None
    suspects = [name for name, flagged in zip(tensors, flags.tolist(), strict=True) if flagged]
    return next((name for name in suspects if not bool(torch.isfinite(tensors[name]).all())), None)


def check_tensors(phase: str, step: int, tensors: dict[str, torch.Tensor],
                  metrics: dict[str, torch.Tensor]) -> None:
    """Every network, target and optimiser state (not only the logged losses) is finite, else Diverged
    naming the step and the first tensor that is not."""
    bad = first_nonfinite(tensors)
    if bad is not None:
        raise Diverged(f"{phase} phase diverged at step {step}: {bad} holds NaN or inf values (losses: "
                       f"{_show(to_floats(metrics))})")


def train_loop(phase: str, update: Callable[[], dict[str, torch.Tensor]], *, steps: int, start_step: int,
               log_every: int, checkpoint_every: int, on_log: Callable[[int, dict[str, torch.Tensor]], str],
               save: Callable[[int], None] | None = None,
               on_step: Callable[[int], str | None] | None = None,
               tensors: Callable[[], dict[str, torch.Tensor]] | None = None) -> None:
    """Run `update()` for steps start_step + 1 .. steps.

    on_log(step, metrics) runs every `log_every` steps and at the last one; it writes the log and returns the
    progress bar's text (it raises Diverged to stop); just before it, every tensor that `tensors()` names must
    be finite (check_tensors, the divergence check of the training state). on_step(step) runs after every
    step (evaluation: it returns text for the bar when it evaluated, and may raise Pruned). save(step)
    checkpoints every `checkpoint_every` steps before the last (the caller saves the final state itself), and
    the step at which SIGINT / SIGTERM stops the loop (plas.train.interrupt): the loop then raises Interrupted
    with the phase, the last completed step and the step a resumed run starts from.
    """
    bar = tqdm(total=steps, initial=start_step, desc=f"{phase:>6}", unit="step", mininterval=1.0,
               dynamic_ncols=True)
    latest, done, saved = "", start_step, start_step if save is not None else None
    try:
        with interrupt.deferred():  # Ctrl-C / SIGTERM: stop after the step in progress, checkpointed
            for step in range(start_step + 1, steps + 1):
                metrics = update()
                logged = step % log_every == 0 or step == steps
                if logged:
                    if tensors is not None:
                        check_tensors(phase, step, tensors(), metrics)
                    latest = on_log(step, metrics)
                extra = on_step(step) if on_step else None
                if extra:
                    latest = f"{latest} {extra}"
                if logged or extra:
                    bar.set_postfix_str(latest, refresh=False)
                stop = interrupt.requested()  # read once: a later signal stops at the end of the next step
                if save is not None and (stop or (step % checkpoint_every == 0 and step < steps)):
                    save(step)
                    saved = step
                done = step
                bar.update(1)
                if stop:
                    interrupt.stop()
    except interrupt.Interrupted as e:
        e.phase, e.step, e.resume_step = phase, done, saved
        raise
    finally:
        bar.close()
