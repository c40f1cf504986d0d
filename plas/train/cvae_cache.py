"""Phase 1 with a shared cache: a CVAE trained once per (data, CVAE settings, seed) and reused by every run
that needs the same one, also by jobs running at the same time (one trains it under a lock, the others wait,
saying so, at most `cvae_lock_timeout` seconds). Cache entries are checked before use (plas.files): a damaged
one is set aside and trained again, an unsafe one is refused. A read-only cache that holds the CVAE is used as
it is."""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from plas.algo import make_cvae, make_cvae_trainer
from plas.algo.networks import CVAE
from plas.config import Config
from plas.data.batch import TensorBuffer
from plas.files import DamagedFile, load_torch, save_torch, set_aside
from plas.train.baseline import baseline_path
from plas.train.loop import train_loop
from plas.train.modes import step_function
from plas.train.prepare import RunInputs
from plas.train.run_dir import RunRefused
from plas.utils import LockTimeout, file_lock, remove_stale_tmp, resolve_path


def cvae_key(fp: str, cfg: Config | DictConfig, obs_dim: int, action_dim: int, max_action: float) -> str:
    """What a trained CVAE depends on: the data, the CVAE settings (`cvae.impl` too: the two implementations
    agree to float rounding, not bit for bit), the seed (and the device type, since CPU and CUDA runs draw
    different random numbers). `cvae.cuda_graph` never counts (a captured step gives the uncaptured one's
    results: plas.config.NOT_IN_DIGEST)."""
    settings = OmegaConf.to_container(OmegaConf.structured(cfg.cvae), resolve=True)
    settings.pop("cuda_graph", None)
    settings.pop("size_rule", None)  # (the width it picks is in cvae.hidden; keys made before it stay valid)
    spec = {"data": fp, "cvae": settings, "seed": cfg.seed,
            "obs_dim": obs_dim, "action_dim": action_dim, "max_action": max_action}
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:20]


def cache_paths(cfg: Config | DictConfig, key: str) -> tuple[Path, Path, Path]:
    """The cached CVAE, the checkpoint of its unfinished training, and the one before that."""
    cache_dir = resolve_path(cfg.cvae_cache_dir)
    return (cache_dir / f"cvae-{key}.pt", cache_dir / f"cvae-{key}.partial.pt",
            cache_dir / f"cvae-{key}.partial.previous.pt")


def lock_path(cvae_path: Path) -> Path:
    """The lock of a cached CVAE's files (cvae-KEY.lock)."""
    return cvae_path.with_suffix(".lock")


def check_cache_entries(cfg: Config, key: str) -> None:
    """Before a run writes anything: refuse (plas.files.UnsafeFile) a cache entry for this key that holds more
    than data, and (RunRefused, one line) a lock of this key's files that is not a file. Damaged entries are
    left to the CVAE phase, which sets them aside."""
    path = cache_paths(cfg, key)[0]
    for lock in (lock_path(path), lock_path(baseline_path(cfg, key))):
        if lock.exists() and not lock.is_file():
            raise RunRefused(f"{lock} is {'a directory' if lock.is_dir() else 'not a regular file'}, not the "
                             "lock file plas keeps in the CVAE cache: remove it (or use another "
                             "cvae_cache_dir)")
    for path in cache_paths(cfg, key):
        if path.is_file():
            try:
                load_torch(path, "cpu")
            except DamagedFile:
                pass


CACHED_KEYS = ("cvae",)
PARTIAL_KEYS = ("trainer", "step", "generator", "torch_rng")


def _load_entry(path: Path, key: str, device: torch.device, keys: tuple[str, ...]) -> dict | None:
    """A cache file's state, or None (with a line) when it is damaged or is not this key's: it is set aside
    and never read again. UnsafeFile passes."""
    try:
        state, _ = load_torch(path, device)
    except DamagedFile as e:
        problem = str(e)
    else:
        if isinstance(state, dict) and state.get("key") == key and all(k in state for k in keys):
            return state
        problem = f"{path}: not a cache entry of CVAE {key} (another key, or keys missing)"
    aside = set_aside(path)
    print(f"[plas] {problem}; discarded" + (f" (kept as {aside.name})" if aside else ""), flush=True)
    return None


def cvae_phase(cfg: Config, key: str, inputs: RunInputs, buffer: TensorBuffer, device: torch.device,
               graphed: bool, on_log: Callable[[int, dict], str]) -> tuple[CVAE, bool]:
    """The run's CVAE (of key `cvae_key`): loaded from the cache, or trained (resuming an interrupted
    training, its steps in CUDA graphs where `graphed`) and cached. Returns (cvae, reused)."""
    d = inputs.data
    path, partial, previous = cache_paths(cfg, key)
    cvae = make_cvae(d.obs_dim, d.action_dim, inputs.max_action, cfg.cvae).to(device)
    with cvae_lock(lock_path(path), cfg.cvae_lock_timeout) as locked:
        if locked:  # no other process writes this CVAE's files now: temporary files are a killed writer's
            remove_stale_tmp(path.parent, [path.name, partial.name, previous.name])
        if path.is_file():
            state = _load_entry(path, key, device, CACHED_KEYS)
            if state is not None:
                cvae.load_state_dict(state["cvae"])
                print(f"[plas] CVAE phase: reusing cached CVAE {path}", flush=True)
                return cvae, True
            print(f"[plas] CVAE phase: training CVAE {key} again", flush=True)
        _train(cfg, cvae, buffer, device, graphed, key, (partial, previous), on_log)
        save_torch({"cvae": cvae.state_dict(), "key": key, "dataset": cfg.dataset.name,
                    "settings": OmegaConf.to_container(OmegaConf.structured(cfg.cvae))}, path)
        partial.unlink(missing_ok=True)
        previous.unlink(missing_ok=True)
        print(f"[plas] CVAE phase: trained and cached {path}", flush=True)
    return cvae, False


@contextmanager
def cvae_lock(lock: Path, timeout: float | None) -> Iterator[bool]:
    """The CVAE's lock (yields whether it is held: not in a read-only cache without the lock file). Waiting
    for another job says so, and gives up after `timeout` seconds (setting cvae_lock_timeout; None: never)."""
    waited: list[float] = []

    def on_wait() -> None:
        waited.append(time.monotonic())
        limit = ("as long as it takes" if timeout is None
                 else f"at most {timeout:g} s (setting cvae_lock_timeout)")
        print(f"[plas] CVAE phase: another job holds {lock} (it is training this CVAE); waiting {limit}",
              flush=True)

    try:
        with file_lock(lock, timeout=timeout, on_wait=on_wait) as locked:
            if waited:
                print(f"[plas] CVAE phase: the other job released the lock after "
                      f"{time.monotonic() - waited[0]:.0f} s", flush=True)
            yield locked
    except LockTimeout as e:
        raise LockTimeout(e.errno, f"still held by another job after {timeout:g} s (it is training this "
                                   "CVAE; raise setting cvae_lock_timeout, or null to wait as long as it "
                                   "takes)",
                          str(lock)) from None


def _train(cfg: Config, cvae: CVAE, buffer: TensorBuffer, device: torch.device, graphed: bool, key: str,
           partials: tuple[Path, Path], on_log: Callable[[int, dict], str]) -> None:
    trainer = make_cvae_trainer(cvae, cfg.cvae)
    step = 0
    for path in partials:  # an interrupted CVAE phase resumes where it stopped (its newest intact checkpoint)
        state = _load_entry(path, key, device, PARTIAL_KEYS) if path.is_file() else None
        if state is not None:
            trainer.load_state_dict(state["trainer"])
            buffer.generator.set_state(state["generator"])
            torch.set_rng_state(state["torch_rng"])
            if state.get("cuda_rng") is not None and device.type == "cuda":
                torch.cuda.set_rng_state(state["cuda_rng"], device)  # the reparameterisation noise's stream
            step = state["step"]
            print(f"[plas] CVAE phase: resuming from step {step} ({path})", flush=True)
            break

    def save(s: int) -> None:
        save_torch({"trainer": trainer.state_dict(), "step": s, "generator": buffer.generator.get_state(),
                    "torch_rng": torch.get_rng_state(),
                    "cuda_rng": torch.cuda.get_rng_state(device) if device.type == "cuda" else None,
                    "key": key},
                   partials[0], previous=partials[1])

    batch_size = cfg.cvae.batch_size
    update = step_function(lambda: trainer.update(buffer.sample(batch_size)), graphed, "cvae",
                           [buffer.generator])
    train_loop("cvae", update, steps=cfg.cvae.steps, start_step=step, log_every=cfg.log.every,
               checkpoint_every=cfg.checkpoint.every, on_log=on_log, save=save, tensors=trainer.named_tensors)
