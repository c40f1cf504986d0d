"""A sweep's fixed tree and an Optuna study carry the identity of their settings: a debug or short run of a
sweep lands in a tree of its own, a narrowed one in the full sweep's; Hydra resolves the tree once per sweep
(every job of a real multirun in it, a re-run skipping them); a job directory holding another settings' run is
refused; a search with other settings never joins an existing study."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import optuna
import pytest
from conftest import PLAS, write_d4rl_file
from omegaconf import OmegaConf

from plas.cli.train import main as train_main
from plas.config import compose, config_context, settings_digest, sweep_axes, sweep_digest
from plas.sweeps.grid import sweep_tree
from plas.sweeps.job import OtherSettings, check_same_settings
from plas.sweeps.search import (
    CONFIGURATION_ATTR,
    IDENTITY_ATTRS,
    SearchError,
    best_configuration,
    check_study_identity,
    make_storage,
)
from plas.train.run_dir import RunDirectory


def test_axes_and_fixed_overrides_as_the_sweeper_merges_them():
    params = {"dataset": "a,b", "max_latent_action": "mla1,mla2", "seed": "0,1,2", "policy.actor_lr": "1e-4"}
    axes, fixed = sweep_axes(params, ["+sweep=figure6", "dataset=a", "experiment=debug", "policy.steps=5,10",
                                      "hydra/launcher=list", "hydra.sweep.dir=x"])
    # narrowed 'dataset=a' is still one
    assert axes == ["dataset", "max_latent_action", "seed", "policy.steps"]
    assert fixed == ["policy.actor_lr=1e-4", "+sweep=figure6", "experiment=debug"]  # a plain param is fixed


def test_the_tree_is_the_same_for_the_same_settings_and_another_for_other_settings():
    with config_context():
        hc = compose(["+sweep=figure6"], return_hydra_config=True).hydra
        params = OmegaConf.to_container(hc.sweeper.params)

        def digest(*overrides):  # what ${plas.sweep_digest:} gives `plas -m +sweep=figure6 OVERRIDES`
            return sweep_digest(params, ["+sweep=figure6", *overrides])

        real = digest()
        assert str(hc.sweep.dir) == f"outputs/sweeps/figure6/{real}" and len(real) == 16
        # narrowing or widening the sweep's own axes keeps the tree (a narrowed run's jobs are the full
        # sweep's)
        assert digest("dataset=walker2d-medium", "seed=1") == real
        assert (
            digest("dataset=hopper-medium-replay,walker2d-medium", "seed=0,1,2,3", "max_latent_action=mla1")
            == real
        )
        # anything else that changes results gets its own tree; where results go and which implementation runs
        # do not
        assert len({real, digest("experiment=debug"), digest("policy.steps=50")}) == 3
        assert digest("cvae_cache_dir=/elsewhere", "policy.impl=reference", "device=cpu") == real


def test_an_optuna_study_name_and_directory_carry_the_settings():
    def sweeper(*extra):
        hc = compose(
            ["+sweep=optuna-mla", "dataset=hopper-medium", "seed=0", *extra], return_hydra_config=True
        ).hydra
        return str(hc.sweeper.study_name), str(hc.sweep.dir)

    with config_context():
        (real, real_dir), (debug, debug_dir) = sweeper(), sweeper("experiment=debug")
        assert real.startswith("mla-hopper-medium-seed0-") and debug.startswith("mla-hopper-medium-seed0-")
        assert (
            real != debug and real_dir == f"outputs/optuna/{real}" and debug_dir == f"outputs/optuna/{debug}"
        )
        # the searched key is an axis: another search space is the same settings (refused by the space check)
        assert real.endswith(
            sweep_digest(
                {"policy.max_latent_action": "interval(0.25, 3.0)"},
                [
                    "+sweep=optuna-mla",
                    "dataset=hopper-medium",
                    "seed=0",
                    "policy.max_latent_action=choice(0.5,1)",
                ],
            )
        )


def test_a_study_is_continued_only_with_its_own_settings_and_objective(tmp_path):
    url = f"sqlite:///{tmp_path / 'optuna.db'}"
    study = optuna.create_study(study_name="s", storage=make_storage(url), direction="maximize")
    mine = {IDENTITY_ATTRS[0]: "aaaaaaaaaaaaaaaa", IDENTITY_ATTRS[1]: "final_normalized_score"}
    check_study_identity(study, mine, "s", url)  # a new study records what it searches with
    assert optuna.load_study(study_name="s", storage=url).user_attrs == mine
    study.tell(study.ask(), 1.0)
    check_study_identity(study, dict(mine), "s", url)  # the same command continues it
    debug = {**mine, IDENTITY_ATTRS[0]: "bbbbbbbbbbbbbbbb"}
    with pytest.raises(
        SearchError, match="plas_settings_digest aaaaaaaaaaaaaaaa.*plas_settings_digest bbbbbbbbbbbbbbbb"
    ):
        check_study_identity(study, debug, "s", url)
    with pytest.raises(
        SearchError, match="plas_objective final_normalized_score.*plas_objective final_return"
    ):
        check_study_identity(study, {**mine, IDENTITY_ATTRS[1]: "final_return"}, "s", url)
    # a study made before studies recorded it, with trials: its settings are unknown, so it is not continued
    old = optuna.create_study(study_name="old", storage=make_storage(url))
    old.tell(old.ask(), 1.0)
    with pytest.raises(SearchError, match="plas_settings_digest None"):
        check_study_identity(old, mine, "old", url)


def test_the_study_reports_its_best_configuration_not_its_best_trial(tmp_path):
    study = optuna.create_study(study_name="s", storage=make_storage(f"sqlite:///{tmp_path / 'o.db'}"),
                                direction="maximize")
    assert best_configuration(study) is None
    for value, config in [(1.0, "a/d"), (3.4, "a/d"), (2.5, "b/d")]:
        trial = study.ask({"m": optuna.distributions.FloatDistribution(0, 1)})
        trial.set_user_attr(CONFIGURATION_ATTR, config)
        study.tell(trial, value)
    study.tell(study.ask(), state=optuna.trial.TrialState.FAIL)  # not completed: not a candidate
    # 'a/d' drew the same settings twice (one configuration, mean 2.2): 'b/d' is the best configuration
    best = best_configuration(study)
    assert (best["configuration"], best["value"], best["n"], best["configurations"], best["trials"]) == (
        "b/d", 2.5, 1, 2, 3)


def test_a_job_directory_holding_a_run_of_other_settings_is_refused(tmp_path):
    with config_context():
        real, debug = (
            compose(["dataset=hopper-medium"]),
            compose(["dataset=hopper-medium", "experiment=debug"]),
        )
    d = tmp_path / "job"
    check_same_settings(real, d)  # nothing there yet
    RunDirectory(d).write_summary({"settings_digest": settings_digest(debug), "status": "completed"})
    check_same_settings(debug, d)  # its own run: skipped or resumed as usual
    with pytest.raises(OtherSettings, match=f"settings digest {settings_digest(debug)}; this job's is "
                                            f"{settings_digest(real)}"):
        check_same_settings(real, d)
    RunDirectory(d).write_summary({"status": "completed"})  # a run that recorded no digest: as before
    check_same_settings(real, d)


def run(cmd: list[str], cwd: Path, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def list_jobs(command, tmp_path: Path, env: dict, *overrides: str) -> tuple:
    """`plas -m +sweep=figure6 OVERRIDES hydra/launcher=list` (plas's main() in-process, in tmp_path): Hydra
    composes the sweep and each job as a real multirun does (BasicSweeper, load_sweep_config), and the
    launcher lists each job's directory."""
    out = tmp_path / "jobs.json"
    done = command(train_main, "-m", "+sweep=figure6", *overrides, "hydra/launcher=list",
                   f"hydra.launcher.json={out}", cwd=tmp_path,
                   env={k: env[k] for k in ("PLAS_CVAE_CACHE", "PLAS_DATA_DIR")})
    assert done.code == 0, done.err[-3000:]
    return done, json.loads(out.read_text())


def test_hydra_resolves_the_tree_once_per_sweep_with_its_non_swept_overrides(tmp_path, plas_env, command):
    # two datasets whose files set different defaults (hopper-medium-replay: small CVAE, mla 0.5) and two
    # seeds: every job's directory is in the one tree of the sweep's non-swept overrides, not of its own
    # settings
    fixed = ["experiment=debug", "eval.episodes=1"]
    r, jobs = list_jobs(command, tmp_path, plas_env, *fixed, "dataset=hopper-medium,hopper-medium-replay",
                        "seed=0,1", "max_latent_action=mla1")
    with config_context():
        tree, real_tree = sweep_tree("figure6", fixed), sweep_tree("figure6")
    assert tree != real_tree and f"in {tree}; nothing was run" in r.out
    assert len(jobs) == 4 and {Path(j["run_dir"]).parents[4].as_posix() for j in jobs} == {tree}
    assert {j["cvae_hidden"][0] for j in jobs} == {32}  # experiment=debug applies to every job


@pytest.mark.slow  # three `plas` multiruns: about 30 s on an idle 2-core machine
def test_a_debug_multirun_lands_in_its_own_tree_and_a_rerun_skips_its_jobs(tmp_path, plas_env, command):
    data = write_d4rl_file(tmp_path / "data" / "hopper.hdf5")
    fixed = ["experiment=debug", f"dataset.path={data}", "eval.episodes=1"]
    debug = [*PLAS, "-m", "+sweep=figure6", *fixed, "dataset=hopper-medium,hopper-medium-replay", "seed=0",
             "max_latent_action=mla1"]
    r = run(debug, tmp_path, plas_env)
    assert r.returncode == 0, r.stderr[-3000:]
    with config_context():
        tree = sweep_tree("figure6", fixed)
        real_tree = sweep_tree("figure6", [f"dataset.path={data}"])
    runs = sorted((tmp_path / "outputs").rglob("summary.json"))
    assert [p.parent.relative_to(tmp_path).as_posix() for p in runs] == [
        f"{tree}/{d}/eval.episodes=1/experiment=debug/max_latent_action=mla1/seed=0"
        for d in ("hopper-medium", "hopper-medium-replay")]
    summaries = [json.loads(p.read_text()) for p in runs]
    assert len({s["settings_digest"] for s in summaries}) == 2 and all(
        s["status"] == "completed" for s in summaries
    )
    # Hydra's .hydra/config.yaml gives each run's own settings digest (what `plas-sweep summary --best` uses)
    assert [settings_digest(OmegaConf.load(p.parent / ".hydra" / "config.yaml")) for p in runs] == [
        s["settings_digest"] for s in summaries]
    # the same command again: the same tree, both jobs skipped
    r2 = run(debug, tmp_path, plas_env)
    assert r2.returncode == 0 and r2.stdout.count("already completed; skipping") == 2, r2.stderr[-3000:]
    assert sorted((tmp_path / "outputs").rglob("summary.json")) == runs
    # the real sweep: another tree for every job
    r3, jobs = list_jobs(command, tmp_path, plas_env, f"dataset.path={data}",
                         "dataset=hopper-medium,hopper-medium-replay", "seed=0", "max_latent_action=mla1")
    assert real_tree != tree and {Path(j["run_dir"]).parents[2].as_posix() for j in jobs} == {real_tree}
    assert not any(j["completed"] for j in jobs)
