"""Checks of a collection before anything is trained or written: its output path, its work folder and the
disk space the whole collection will take (each a one-line CollectError)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import h5py

from plas.utils import unwritable


class CollectError(ValueError):
    """A bad collection setting, reported as one line before anything is trained or written."""


def check_out(out: Path, env_id: str, level: str, size: str) -> bool:
    """Whether `out` already holds this collection (complete, and its metadata names this env, level and size,
    or does not say: nothing to do). A directory, an unwritable folder, or any other file at `out` is refused:
    plas-collect never overwrites a file it did not finish for these settings."""
    if out.is_dir():
        raise CollectError(f"setting 'out' ({out}) is a directory; name the .hdf5 file to write")
    if out.exists() or out.is_symlink():
        made = _made_for(out)
        if made is None:
            raise CollectError(f"setting 'out': {out} exists and is not a complete plas-collect dataset; "
                               "delete it or set out= to another file")
        wanted = {"env_id": env_id, "level": level, "size": None if level == "medium-replay" else size}
        differs = [k for k, v in wanted.items() if v is not None and made.get(k) not in (None, v)]
        if differs:
            has = ", ".join(f"{k} {made[k]}" for k in differs)
            wants = ", ".join(f"{k} {wanted[k]}" for k in differs)
            raise CollectError(f"setting 'out': {out} already holds another collection ({has}; this one has "
                               f"{wants}); delete it or set out= to another file")
        return True
    problem = unwritable(out.parent)
    if problem:
        raise CollectError(f"setting 'out' ({out}) cannot be written: {problem}")
    return False


def _made_for(path: Path) -> dict[str, str | None] | None:
    """The env_id, level and size that a complete plas-collect file's metadata records (None where it records
    none); None for a file that is not a complete HDF5 dataset."""
    try:
        with h5py.File(path, "r") as f:
            if not bool(f.attrs.get("complete", False)):
                return None
            out = {}
            for key in ("env_id", "level", "size"):
                node = f.get(f"metadata/{key}")
                value = node[()] if isinstance(node, h5py.Dataset) and node.shape == () else None
                out[key] = value.decode(errors="replace") if isinstance(value, bytes) else value
    except (OSError, ValueError, TypeError):
        return None
    return {k: None if v is None else str(v) for k, v in out.items()}


def check_work_dir(work_dir: Path) -> None:
    problem = unwritable(work_dir)
    if problem:
        raise CollectError(f"setting 'work_dir' ({work_dir}) cannot be written: {problem}")


def row_bytes(env) -> int:
    """Bytes of one transition in D4RL's columns: float32 observations, next observations, actions and
    reward, two bools, float64 qpos and qvel."""
    obs, act = env.observation_space.shape[0], env.action_space.shape[0]
    model = getattr(env.unwrapped, "model", None)
    sim = (getattr(model, "nq", 0) + getattr(model, "nv", 0)) if model is not None else 0
    return 4 * (2 * obs + act + 1) + 2 + 8 * sim


def _existing(path: Path) -> Path:
    for p in (path, *path.parents):
        if p.exists():
            return p
    return Path("/")


def used(folder: Path) -> int:
    """Bytes the files under `folder` take (an interrupted collection's, which a resume reuses)."""
    if not folder.is_dir():
        return 0
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file() and not p.is_symlink())


def check_disk_space(needs: list[tuple[Path, int, str]]) -> None:
    """Each (folder, bytes, what for) fits in the free space of its file system (folders on one file system
    add up): one line with what is needed and what is free, before anything is trained or written."""
    per_device: dict[int, list] = {}
    for folder, size, what in needs:
        where = _existing(folder)
        entry = per_device.setdefault(os.stat(where).st_dev, [where, 0, []])
        entry[1] += max(0, size)
        entry[2].append(what)
    for where, size, whats in per_device.values():
        free = shutil.disk_usage(where).free
        if size > free:
            raise CollectError(f"not enough disk space: the collection needs about {_gb(size)} on {where} "
                               f"({', '.join(whats)}) and {_gb(free)} is free; free some, or set out= / "
                               "work_dir= elsewhere")


def _gb(n: int) -> str:
    return f"{n / 1e9:.2f} GB" if n >= 1e8 else f"{n / 1e6:.1f} MB"
