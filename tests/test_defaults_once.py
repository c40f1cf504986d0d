"""Every default is written once: the schema (plas/config.py) holds it, and neither conf/config.yaml nor the
group options its defaults list chooses (network: paper, max_latent_action: mla2, perturbation: eps0, the
default dataset with its includes, logger: csv, ...) writes it again; nor does every option of a group
overwrite a default of the schema (one that would then never apply). Read from the files with yaml: nothing
is composed."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml
from omegaconf import MISSING

from plas.config import CONFIG_DIR, SETTINGS

CONF = Path(CONFIG_DIR)


def _leaves(tree: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted key -> value of each leaf of a config file's values (a list is one leaf)."""
    if not isinstance(tree, dict):
        return {prefix: tree}
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if key in ("defaults", "hydra"):
            continue
        out.update(_leaves(value, f"{prefix}{key}." if not isinstance(value, dict) or value else prefix + key)
                   if isinstance(value, dict) else {f"{prefix}{key}": value})
    return out


def _read(path: Path) -> tuple[dict, list]:
    """(the values a config file sets, under the keys they land in; its defaults list)."""
    text = path.read_text()
    data = yaml.safe_load(text) or {}
    defaults = data.get("defaults") or []
    # Hydra's default package: the group
    if path.parent != CONF and not text.startswith("# @package _global_"):
        for part in reversed(path.parent.relative_to(CONF).parts):
            data = {part: data}
    return data, defaults


def _included(path: Path, seen: set[Path]) -> list[Path]:
    """The file and every file its defaults list includes (not `override`s, hydra/ groups, the schema or
    `group: null`), depth first."""
    if path in seen:
        return []
    seen.add(path)
    files = [path]
    group_dir = path.parent
    for entry in _read(path)[1]:
        if isinstance(entry, str):
            if entry in ("_self_", "plas_schema"):
                continue
            group, option = entry.rpartition("/")[0], entry.rpartition("/")[2]
            folder = CONF / group.lstrip("/") if entry.startswith("/") else group_dir / group
            target = folder / f"{option}.yaml"
        else:
            (key, option), = entry.items()
            if key.startswith("override") or key.lstrip("/").startswith("hydra") or option is None:
                continue
            key = key.removeprefix("optional ").strip()
            folder = CONF / key.lstrip("/") if key.startswith("/") or group_dir == CONF else group_dir / key
            target = folder / f"{option}.yaml"
        assert target.is_file(), f"{path}: {entry} names no file ({target})"
        files += _included(target, seen)
    return files


def _flat(path: Path) -> dict[str, Any]:
    """The leaves a group option sets, with those of the files it includes."""
    out: dict[str, Any] = {}
    for f in reversed(_included(path, set())):
        out.update(_leaves(_read(f)[0]))
    return out


def _default(key: str) -> Any:
    s = SETTINGS.get(key)
    return MISSING if s is None or s.group is not None else s.default


def _default_groups() -> dict[str, str]:
    """group -> the option conf/config.yaml's defaults list chooses."""
    out = {}
    for entry in _read(CONF / "config.yaml")[1]:
        if isinstance(entry, dict):
            (key, option), = entry.items()
            if option is not None and not key.startswith(("override", "hydra")):
                out[key] = option
    return out


def test_the_walk_sees_the_default_composition():
    files = {str(p.relative_to(CONF)) for p in _included(CONF / "config.yaml", set())}
    assert {"config.yaml", "network/paper.yaml", "max_latent_action/mla2.yaml", "perturbation/eps0.yaml",
            "dataset/hopper-medium.yaml", "dataset/base/hopper.yaml", "dataset/base/d4rl.yaml",
            "source/d4rl.yaml", "logger/csv.yaml"} <= files
    assert _flat(CONF / "dataset" / "hopper-medium-replay.yaml")["dataset.level"] == "medium-replay"
    assert _default("policy.max_latent_action") == 2.0 and _default("cvae.hidden") == [750, 750]


def test_no_default_of_the_schema_is_restated_by_the_default_composition():
    restated = []
    for path in _included(CONF / "config.yaml", set()):
        for key, value in _leaves(_read(path)[0]).items():
            default = _default(key)
            if default is not MISSING and value == default and type(value) is type(default):
                restated.append(f"{path.relative_to(CONF)}: {key} = {value!r} (the schema's default)")
    assert not restated, "defaults written twice:\n" + "\n".join(restated)


@pytest.mark.parametrize("group", sorted(_default_groups()))
def test_no_group_overwrites_a_default_of_the_schema_in_every_option(group):
    options = sorted((CONF / group).glob("*.yaml"))
    assert options
    flat = [_flat(p) for p in options]
    common = set.intersection(*(set(f) for f in flat))
    dead = sorted(k for k in common
                  if _default(k) is not MISSING and not all(f[k] == _default(k) for f in flat))
    if group == "dataset":  # each dataset says its own env, name and sizes: the schema's null = "not given"
        dead = [k for k in dead if _default(k) is not None]
    assert not dead, f"every {group} option sets {dead}: the schema's default never applies"
