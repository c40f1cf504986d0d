"""The lock (requirements/lock.txt, compiled by uv from pyproject.toml): it pins every requirement of the
`all` extra to one version that pyproject admits, it was compiled under requirements/pins.txt, and (where CI
sets PLAS_REQUIRE_LOCK=1, having installed with `-c requirements/lock.txt`) the installed versions are the
locked ones."""

from __future__ import annotations

import os
import re
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent
LOCK = ROOT / "requirements" / "lock.txt"
PINS = ROOT / "requirements" / "pins.txt"
# what only torch's CUDA build (PyPI's, on Linux) pulls in: absent beside its CPU build
CUDA_ONLY = ("nvidia-", "cuda-", "triton")


def locked(text: str) -> dict[str, tuple[Version, Requirement]]:
    """name -> (version, requirement line) of a uv-compiled requirements file (comments and `-e` lines
    skipped); a name pinned twice (under different markers) is refused, the study's numbers would depend on
    the platform."""
    out: dict[str, tuple[Version, Requirement]] = {}
    for number, line in enumerate(text.splitlines(), 1):
        line = line.split(" #")[0].strip()
        if not line or line.startswith(("#", "-")):
            continue
        req = Requirement(line)
        specs = list(req.specifier)
        exact = len(specs) == 1 and specs[0].operator == "=="
        assert exact, f"lock line {number} is not an exact pin: {line}"
        name = canonicalize_name(req.name)
        assert name not in out, f"lock line {number}: {req.name} is pinned twice"
        out[name] = (Version(specs[0].version), req)
    return out


def requirements_of_all(project: dict) -> list[Requirement]:
    """The core requirements and those of every extra that `all` names (`plas[a,b]` expanded)."""
    extras = project["optional-dependencies"]
    reqs, todo, seen = [Requirement(r) for r in project["dependencies"]], ["all"], set()
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for line in extras[extra]:
            req = Requirement(line)
            if canonicalize_name(req.name) == "plas":
                todo.extend(req.extras)
            else:
                reqs.append(req)
    return reqs


def test_locked_parser_refuses_ranges_and_repeats():
    assert locked("numpy==2.4.6\n    # via plas\n")[canonicalize_name("numpy")][0] == Version("2.4.6")
    with pytest.raises(AssertionError, match="not an exact pin"):
        locked("numpy>=2\n")
    with pytest.raises(AssertionError, match="pinned twice"):
        locked("numpy==2.4.6 ; python_full_version < '3.12'\nnumpy==2.5.5 ; python_full_version >= '3.12'\n")


def test_requirements_of_all_expands_the_self_reference():
    project = {"dependencies": ["torch>=2"], "optional-dependencies": {
        "a": ["h5py"], "b": ["optuna>=4"], "c": ["never"], "all": ["plas[a,b]"]}}
    assert sorted(r.name for r in requirements_of_all(project)) == ["h5py", "optuna", "torch"]


def test_the_lock_pins_every_requirement_of_all_within_pyproject():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = locked(LOCK.read_text())
    env = default_environment() | {"extra": ""}
    problems = []
    for req in requirements_of_all(project):
        if req.marker is not None and not req.marker.evaluate(env):
            continue
        name = canonicalize_name(req.name)
        if name not in pins:
            problems.append(f"{req} is not in the lock")
        elif not req.specifier.contains(pins[name][0], prereleases=True):
            problems.append(f"{req}: the lock has {pins[name][0]}")
        for extra in req.extras:  # e.g. gymnasium[mujoco]: what the extra pulls is locked too
            problems += [f"{req}: {r.name} (extra {extra}) is not in the lock"
                         for r in map(Requirement, metadata.requires(req.name) or [])
                         if r.marker is not None and r.marker.evaluate(env | {"extra": extra})
                         and canonicalize_name(r.name) not in pins]
    assert not problems, "requirements/lock.txt is stale (refresh it with the command in its header):\n" + \
        "\n".join(problems)


def test_the_lock_was_compiled_from_pyproject_under_the_pins():
    header = LOCK.read_text().splitlines()[:3]
    command = next(line for line in header if "uv pip compile" in line)
    assert "pyproject.toml" in command and "--extra all" in command and "--constraint requirements/pins.txt" \
        in command and "-o requirements/lock.txt" in command, command
    pins = locked(LOCK.read_text())
    for name, (version, _) in locked(PINS.read_text()).items():
        assert pins[name][0] == version, \
            f"requirements/pins.txt has {name}=={version}, the lock {pins[name][0]}"


@pytest.mark.skipif(os.environ.get("PLAS_REQUIRE_LOCK") != "1",
                    reason="the installed versions are checked where the install used the lock (.ci/run sets "
                           "PLAS_REQUIRE_LOCK=1)")
def test_the_installed_versions_are_the_locked_ones():
    env = default_environment() | {"extra": ""}
    wrong = []
    for name, (version, req) in locked(LOCK.read_text()).items():
        if req.marker is not None and not req.marker.evaluate(env):
            continue
        try:
            installed = Version(metadata.version(name))
        except metadata.PackageNotFoundError:
            if not name.startswith(CUDA_ONLY):
                wrong.append(f"{name} not installed (locked {version})")
            continue  # a dependency of torch's CUDA build only, with torch's CPU build installed
        # torch's CPU build is 2.13.0+cpu: the local label is the build, the release is locked
        if Version(re.sub(r"\+.*", "", str(installed))) != version:
            wrong.append(f"{name} {installed} (locked {version})")
    assert not wrong, "installed against the lock: " + ", ".join(wrong)
