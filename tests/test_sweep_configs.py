"""The appendix's sweeps in sweeps/: job counts and settings when listed, narrowing from the command line, the
`list` launcher (runs nothing), and that Hydra discovers the project's plugins in the editable install."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from plas.sweeps.grid import expand_sweep, resolve_jobs

REPO = Path(__file__).resolve().parent.parent
MUJOCO12 = {f"{env}-{level}" for env in ("halfcheetah", "hopper", "walker2d")
            for level in ("random", "medium", "medium-replay")} | {
    "halfcheetah-medium-expert", "walker2d-medium-expert", "hopper-medium-expert-b"}
MORE24 = {"maze2d-umaze", "maze2d-medium", "maze2d-large", "antmaze-umaze", "antmaze-umaze-diverse",
          "antmaze-medium-play", "antmaze-medium-diverse", "antmaze-large-play", "antmaze-large-diverse",
          *(f"{t}-{k}" for t in ("pen", "hammer", "door", "relocate") for k in ("human", "cloned", "expert")),
          "kitchen-complete", "kitchen-partial", "kitchen-mixed"}


def settings(jobs: list[list[str]]) -> list[dict[str, str]]:
    return [dict(o.split("=", 1) for o in job) for job in jobs]


@pytest.mark.parametrize("name, n, axes", [
    ("figure6", 144, {"dataset": MUJOCO12, "max_latent_action": {"mla0.5", "mla1", "mla2", "mla3"},
                      "seed": {"0", "1", "2"}}),
    ("figure7", 216, {"dataset": MUJOCO12, "seed": {"0", "1", "2"},
                      "perturbation": {"eps0", "eps0.01", "eps0.05", "eps0.1", "eps0.2", "eps0.5"}}),
    ("tables2-3", 78, {"dataset": MUJOCO12 | {"hopper-medium-expert"}, "perturbation": {"eps0", "eps0.05"},
                       "seed": {"0", "1", "2"}}),
    ("tables4-5", 216, {"dataset": MORE24, "max_latent_action": {"mla0.5", "mla1", "mla2"},
                        "seed": {"0", "1", "2"}}),
])
def test_each_appendix_sweep_lists_its_full_grid(name, n, axes):
    jobs = settings(expand_sweep(name))
    assert len(jobs) == n
    assert all(job["+sweep"] == name for job in jobs)
    for key, values in axes.items():
        assert {job[key] for job in jobs} == values, key
    # a full grid: every combination exactly once
    combos = Counter(tuple(job[k] for k in sorted(axes)) for job in jobs)
    assert len(combos) == n and set(combos.values()) == {1}


def test_narrowing_from_the_command_line():
    jobs = settings(expand_sweep("figure6", ["dataset=hopper-medium,walker2d-medium", "seed=0"]))
    assert len(jobs) == 8
    assert {j["dataset"] for j in jobs} == {"hopper-medium", "walker2d-medium"} and {
        j["seed"] for j in jobs
    } == {"0"}
    assert len(expand_sweep("tables2-3", ["perturbation=eps0.05"])) == 39


def test_resolved_settings_follow_the_dataset_defaults_and_the_sweep_axis():
    # Tables 2-3 keep each dataset's max latent action (0.5 for hopper-medium-replay) and CVAE size; Figure
    # 6's axis overrides the dataset file's default.
    t23 = resolve_jobs("tables2-3", expand_sweep("tables2-3", ["dataset=hopper-medium-replay,walker2d-medium",
                                                               "seed=1"]))
    got = {(r["dataset"], r["epsilon"]): (r["max_latent_action"], r["cvae_hidden"]) for r in t23}
    assert got == {
        ("hopper-medium-replay", 0.0): (0.5, [128, 128]),
        ("hopper-medium-replay", 0.05): (0.5, [128, 128]),
        ("walker2d-medium", 0.0): (2.0, [750, 750]),
        ("walker2d-medium", 0.05): (2.0, [750, 750]),
    }
    f6 = resolve_jobs("figure6", expand_sweep("figure6", ["dataset=hopper-medium-replay", "seed=0"]))
    assert sorted(r["max_latent_action"] for r in f6) == [0.5, 1.0, 2.0, 3.0]
    f7 = resolve_jobs("figure7", expand_sweep("figure7", ["dataset=halfcheetah-medium-expert", "seed=2"]))
    assert sorted(r["epsilon"] for r in f7) == [0.0, 0.01, 0.05, 0.1, 0.2, 0.5]
    assert {r["max_latent_action"] for r in f7} == {0.5}
    # every one of Tables 4-5's 24 datasets composes (their files are in conf/dataset/)
    t45 = resolve_jobs("tables4-5", expand_sweep("tables4-5", ["seed=0", "max_latent_action=mla1"]))
    assert {r["dataset"] for r in t45} == MORE24 and {r["max_latent_action"] for r in t45} == {1.0}


def test_list_launcher_shows_jobs_and_runs_nothing(tmp_path, plas_env, command):
    """plas's main() in-process, as the console script calls it."""
    from plas.cli.train import main

    out = tmp_path / "jobs.json"
    sweep_dir = tmp_path / "sweep"
    r = command(
        main,
        "-m",
        "+sweep=figure6",
        "hydra/launcher=list",
        "dataset=hopper-medium-replay,walker2d-medium",
        "seed=0",
        f"hydra.sweep.dir={sweep_dir}",
        f"hydra.launcher.json={out}",
        env={k: plas_env[k] for k in ("PLAS_CVAE_CACHE", "PLAS_DATA_DIR")},
    )
    assert r.code == 0, r.err[-3000:]
    assert "8 jobs (0 already completed), 2 distinct CVAEs" in r.out
    rows = json.loads(out.read_text())
    assert len(rows) == 8
    assert {(x["dataset"], x["max_latent_action"]) for x in rows} == {
        (d, m) for d in ("hopper-medium-replay", "walker2d-medium") for m in (0.5, 1.0, 2.0, 3.0)}
    # deterministic run directories named by the job's settings, so a re-launch finds its own jobs
    assert {
        Path(x["run_dir"]).relative_to(sweep_dir).as_posix()
        for x in rows
        if x["dataset"] == "walker2d-medium"
    } == {f"walker2d-medium/max_latent_action=mla{m}/seed=0" for m in ("0.5", "1", "2", "3")}
    assert not sweep_dir.exists()  # nothing written, nothing trained
    assert not (tmp_path / "cvae_cache").exists()


def test_plugins_are_discovered_from_the_editable_install():
    code = ("from hydra.core.plugins import Plugins\n"
            "from hydra.plugins.launcher import Launcher\nfrom hydra.plugins.sweeper import Sweeper\n"
            "from hydra.plugins.search_path_plugin import SearchPathPlugin\n"
            "import hydra_plugins\n"
            "names = lambda t: sorted(p.__name__ for p in Plugins.instance().discover(t))\n"
            "print(names(Sweeper), names(Launcher), names(SearchPathPlugin), list(hydra_plugins.__path__))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/", timeout=120)
    assert r.returncode == 0, r.stderr
    assert (
        "PlasOptunaSweeper" in r.stdout and "ListLauncher" in r.stdout and "PlasSweepsSearchPath" in r.stdout
    )
    assert "JoblibLauncher" in r.stdout and "LocalLauncher" in r.stdout  # the launchers of the `sweeps` extra
    # a namespace package shared with other plugins
    assert not (REPO / "hydra_plugins" / "__init__.py").exists()
