"""The settings that depend on the run's device, checked and resolved against it before anything is written:
CUDA graphs of the steps (`cvae.cuda_graph`, `policy.cuda_graph`; auto = on where CUDA is used) and the
CUDA-only `precision: tf32`."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from plas.algo.fast.graphs import GraphedStep, graphs_supported
from plas.config import Config, SettingError

PHASES = ("cvae", "policy")


def cuda_graph_on(cfg: Config, phase: str, device: torch.device) -> bool:
    """Whether `phase`'s steps are captured: `auto` means on with CUDA, the fast implementation and a torch
    that can capture them; `true` where one of those is missing is a SettingError."""
    section = getattr(cfg, phase)
    value = section.cuda_graph.lower()  # (a YAML `true` arrives as the string "True")
    key = f"{phase}.cuda_graph"
    if device.type != "cuda":
        why = f"the run is on {device} (CUDA graphs need device=cuda)"
    elif section.impl != "fast":
        why = f"'{phase}.impl' is {section.impl} (only the fast step is captured)"
    elif not graphs_supported():
        why = f"torch {torch.__version__} cannot register a generator with a CUDA graph (needs torch >= 2.4)"
    else:
        return value != "false"
    if value == "true":
        raise SettingError(f"setting '{key}' is true but {why}; use {key}=auto or false")
    return False


def check_device_settings(cfg: Config, device: torch.device) -> dict[str, bool]:
    """Raise SettingError (one line) for a device-dependent setting the device cannot honour; else whether
    each phase's steps are captured in CUDA graphs (cuda_graph_on), derived once for the run."""
    graphs = {}
    for phase in PHASES:
        graphs[phase] = cuda_graph_on(cfg, phase, device)
        if getattr(cfg, phase).precision == "tf32" and device.type != "cuda":
            raise SettingError(f"setting '{phase}.precision' is tf32, a CUDA mode, but the run is on "
                               f"{device} (use fp32 or bf16)")
    return graphs


def use_device(device: torch.device) -> None:
    """Make a CUDA run's device the current one: streams and graphs are made on the current device."""
    if device.type == "cuda" and device.index is not None:
        torch.cuda.set_device(device)


def step_function(step: Callable[[], dict], graphed: bool, phase: str,
                  generators: Sequence[torch.Generator]) -> Callable[[], dict]:
    """The training loop's update for `phase`: `step` itself, or (graphed) `step` captured in a CUDA graph."""
    if not graphed:
        return step
    return GraphedStep(step, generators, setting=f"{phase}.cuda_graph")
