"""Optuna trials of K seeds (`hydra.sweeper.seeds_per_trial`): the aggregate and its bound against a hand
computation, the pruner fed the members' aggregate, a changed seed set refused, and real searches whose member
runs equal separate `plas` runs of those seeds and whose best.yaml runs."""

from __future__ import annotations

import csv
import json
import math
import re
import shlex
from pathlib import Path
from types import SimpleNamespace

import optuna
import pytest
import yaml
from conftest import search_args, write_d4rl_file
from optuna.trial import TrialState

from plas.cli.train import main as train_main
from plas.sweeps.aggregate import aggregate, describe
from plas.sweeps.search import (
    IDENTITY_ATTRS,
    SEEDS_ATTR,
    MemberReports,
    SearchError,
    check_study_identity,
    make_pruner,
    make_storage,
)
from plas.train.loop import Pruned

# Student's t quantiles with 2 degrees of freedom, from a printed table (not scipy): 0.90, 0.95, 0.975.
T2 = {0.90: 1.885618, 0.95: 2.919986, 0.975: 4.302653}


def test_mean_and_one_sided_t_bound_match_a_hand_computation():
    # 10, 12, 17: mean 13, sample variance (9 + 1 + 16) / 2 = 13, se = sqrt(13 / 3) = 2.081666
    se = math.sqrt(13 / 3)
    a = aggregate([10.0, 12.0, 17.0], "lcb", 0.95)
    assert a["mean"] == 13.0 and a["std"] == pytest.approx(math.sqrt(13), rel=1e-12) and a["n"] == 3
    assert a["value"] == a["lcb"] == pytest.approx(13 - T2[0.95] * se, abs=1e-5)  # 6.921563
    assert a["lcb"] == pytest.approx(6.921563, abs=1e-5)
    assert (a["ci_low"], a["ci_high"]) == pytest.approx((13 - T2[0.975] * se, 13 + T2[0.975] * se), abs=1e-5)
    # level 0.9 (the default): 13 - 1.885618 * 2.081666 = 9.074778; minimising, the bound is the upper one
    assert aggregate([10.0, 12.0, 17.0], "lcb", 0.9)["value"] == pytest.approx(9.074778, abs=1e-5)
    assert aggregate([10.0, 12.0, 17.0], "lcb", 0.9, maximize=False)["value"] == pytest.approx(16.925222,
                                                                                               abs=1e-5)
    mean = aggregate([10.0, 12.0, 17.0], "mean", 0.9)
    assert mean["value"] == 13.0 and mean["lcb"] == pytest.approx(9.074778, abs=1e-5)
    one = aggregate([4.0], "mean")
    assert one["value"] == 4.0 and one["std"] is one["lcb"] is one["ci_low"] is None
    with pytest.raises(ValueError, match="at least 2"):
        aggregate([4.0], "lcb")
    with pytest.raises(ValueError, match="mean, lcb"):
        aggregate([4.0, 5.0], "median")
    assert describe("lcb", 0.9, "final_normalized_score") == "lcb90(final_normalized_score)"
    assert describe("mean", 0.9, "final_return") == "mean(final_return)"


def members(n: int, status: str = "running") -> list:
    """Stand-ins for the members' Runs: MemberReports reads their state and sets their on_eval."""
    return [SimpleNamespace(state=SimpleNamespace(status=status), on_eval=None) for _ in range(n)]


@pytest.mark.parametrize("how", ["mean", "lcb"])
def test_the_pruner_judges_the_members_aggregate_not_any_one_seed(tmp_path, how):
    # A finished trial reported 10 at evaluation 1: the median pruner (from the first trial on, no warm-up)
    # stops a trial whose report there is below 10.
    pruner = make_pruner({"name": "median", "n_startup_trials": 1, "n_warmup_steps": 0, "interval_steps": 1})
    study = optuna.create_study(storage=make_storage(f"sqlite:///{tmp_path / 'o.db'}"), direction="maximize",
                                pruner=pruner)
    first = study.ask()
    first.report(10.0, 1)
    study.tell(first, 10.0)

    def trial_of(scores: list[float]):
        trial = study.ask()
        reports = MemberReports(trial, "MedianPruner", "normalized_score", how, 0.9, True, [0, 1, 2])
        runs = members(3)
        reports.watch(runs)
        for k, score in enumerate(scores[:-1]):
            runs[k].on_eval(500, {"normalized_score": score}, 1)
            assert study.trials[trial.number].intermediate_values == {}  # waits for every member
        return trial, lambda: runs[-1].on_eval(500, {"normalized_score": scores[-1]}, 1)

    # one seed at 20 (it alone would go on), the aggregate below 10: pruned
    trial, last = trial_of([20.0, 1.0, 1.0])
    said = re.escape(describe(how, 0.9, "normalized_score"))
    with pytest.raises(Pruned, match=f"MedianPruner after evaluation 1 .*{said} over seeds 0, 1, 2"):
        last()
    expected = aggregate([20.0, 1.0, 1.0], how, 0.9)["value"]
    assert study.trials[trial.number].intermediate_values == {1: pytest.approx(expected)}
    # one seed at 9 (it alone would be pruned), the mean 11 above: the mean goes on; its lcb,
    # 11 - 1.885618 * 2 / sqrt(3) = 8.82, is below 10: pruned
    trial, last = trial_of([9.0, 11.0, 13.0])
    if how == "mean":
        last()
        assert study.trials[trial.number].intermediate_values == {1: 11.0}
    else:
        with pytest.raises(Pruned):
            last()
        assert study.trials[trial.number].intermediate_values[1] == pytest.approx(11 - T2[0.9] * 2 / 3 ** 0.5,
                                                                                   abs=1e-5)
    # a member that stopped (diverged) leaves the trial unreported: it fails as a whole
    trial = study.ask()
    reports = MemberReports(trial, "MedianPruner", "normalized_score", how, 0.9, True, [0, 1])
    runs = members(2)
    reports.watch(runs)
    runs[1].state.status = "diverged"
    runs[0].on_eval(500, {"normalized_score": 0.0}, 1)
    assert study.trials[trial.number].intermediate_values == {}


def test_a_study_keeps_its_seeds(tmp_path):
    study = optuna.create_study(storage=make_storage(f"sqlite:///{tmp_path / 'o.db'}"), study_name="s")
    mine = {IDENTITY_ATTRS[0]: "d", IDENTITY_ATTRS[1]: "mean(final_normalized_score)", SEEDS_ATTR: [0, 1, 2]}
    check_study_identity(study, mine, "s", "here")  # a new study records them
    assert study.user_attrs[SEEDS_ATTR] == [0, 1, 2]
    study.ask()
    check_study_identity(study, mine, "s", "here")  # the same seeds continue it
    with pytest.raises(SearchError, match="on seeds 0, 1, 2; this command on seeds 5, 6, 7"):
        check_study_identity(study, {**mine, SEEDS_ATTR: [5, 6, 7]}, "s", "here")
    one_seed = {k: v for k, v in mine.items() if k != SEEDS_ATTR}
    with pytest.raises(SearchError, match="this command on one seed per trial"):
        check_study_identity(study, one_seed, "s", "here")


# ---- real searches ------------------------------------------------------------------------------------
def env_of(tmp_path: Path) -> dict:
    return {"PLAS_CVAE_CACHE": str(tmp_path / "cvae_cache"), "PLAS_DATA_DIR": str(tmp_path / "datasets")}


def data_file(tmp_path: Path) -> Path:
    data = tmp_path / "data" / "hopper.hdf5"
    if not data.is_file():
        write_d4rl_file(data)
    return data


def evals(run_dir: Path) -> list[dict]:
    """eval.csv's numbers (without its wall clock)."""
    rows = list(csv.DictReader((run_dir / "eval.csv").open()))
    return [{k: float(v) for k, v in row.items() if k != "wall_seconds"} for row in rows]


def assert_same_run(member: Path, alone: Path) -> None:
    """A batched member and a separate run of the same settings and seed: the same CVAE, the same
    evaluations (up to floating-point order: the member is one slice of a batched model)."""
    a, b = (json.loads((d / "summary.json").read_text()) for d in (member, alone))
    assert a["status"] == b["status"] == "completed"
    for key in ("settings_digest", "data_fingerprint", "seed", "cvae_key", "max_latent_action"):
        assert a[key] == b[key], key
    # the decoder's evaluation at z = 0: the same, whichever of the two trained the CVAE (and it)
    assert {**a["decoder_baseline"], "reused": None} == {**b["decoder_baseline"], "reused": None}
    ea, eb = evals(member), evals(alone)
    assert [r["step"] for r in ea] == [r["step"] for r in eb] and len(ea) == 2
    for ra, rb in zip(ea, eb, strict=True):
        for key in ("return_mean", "normalized_score"):
            assert ra[key] == pytest.approx(rb[key], rel=1e-6), key


def test_a_three_seed_study_trains_member_runs_equal_to_separate_runs_and_its_best_yaml_runs(tmp_path,
                                                                                            command):
    data, sweep = data_file(tmp_path), tmp_path / "search"
    args = search_args(data, f"hydra.sweep.dir={sweep}", "hydra.sweeper.seeds_per_trial=3",
                       "hydra/sweeper/sampler=grid", "policy.max_latent_action=choice(2)",
                       "hydra.sweeper.n_trials=1", "hydra/sweeper/pruner=none")
    done = command(train_main, *args, cwd=tmp_path, env=env_of(tmp_path))
    assert done.code == 0, done.err[-3000:]
    [name] = optuna.get_all_study_names(f"sqlite:///{sweep / 'optuna.db'}")
    assert name.startswith("mla-hopper-medium-seeds0-2-")
    study = optuna.load_study(study_name=name, storage=f"sqlite:///{sweep / 'optuna.db'}")
    assert study.user_attrs[SEEDS_ATTR] == [0, 1, 2]
    assert study.user_attrs[IDENTITY_ATTRS[1]] == "mean(final_normalized_score)"
    [trial] = study.trials
    assert trial.state == TrialState.COMPLETE
    # every member an ordinary run directory under the trial's, of its seed; the trial's value their mean
    scores = {}
    for seed in (0, 1, 2):
        s = json.loads((sweep / "trial-0000" / f"seed={seed}" / "summary.json").read_text())
        assert s["seed"] == seed and s["status"] == "completed" and s["max_latent_action"] == 2.0
        scores[seed] = s["final_normalized_score"]
        assert trial.user_attrs[f"plas_seed{seed}"] == scores[seed]
    agg = aggregate(list(scores.values()), "mean", 0.9)
    assert trial.value == pytest.approx(agg["mean"], rel=1e-12) and len(trial.intermediate_values) == 2
    row = next(csv.DictReader((sweep / "trials.csv").open()))
    assert [float(row[f"seed{s}"]) for s in (0, 1, 2)] == pytest.approx(list(scores.values()), rel=1e-12)
    for key in ("mean", "lcb", "ci_low", "ci_high"):
        assert float(row[key]) == pytest.approx(agg[key], rel=1e-9), key
    # the last lines: the best, then the command that reruns it on fresh seeds
    last = done.out.strip().splitlines()
    assert "best of 1 configurations" in last[-2] and "best.yaml" in last[-2]
    assert last[-1].startswith("[plas-optuna] rerun the winner on fresh seeds: plas -m ")
    assert last[-1].endswith("policy.max_latent_action=2 seed=3,4,5")
    best = yaml.safe_load((sweep / "best.yaml").read_text())
    assert best["params"] == {"policy.max_latent_action": 2} and best["seeds"] == [0, 1, 2]
    assert best["members"] == scores and best["value"] == pytest.approx(trial.value)
    assert not any(o.startswith(("+sweep", "seed=")) for o in best["overrides"])
    # best.yaml's overrides run with `plas -m` on the study's seeds: three separate runs, equal to the members
    # (and each reusing its seed's CVAE from the cache)
    alone = tmp_path / "alone"
    done = command(train_main, "-m", *best["overrides"], "seed=0,1,2", f"hydra.sweep.dir={alone}",
                   "hydra.sweep.subdir=${seed}", cwd=tmp_path, env=env_of(tmp_path))
    assert done.code == 0, done.err[-3000:]
    for seed in (0, 1, 2):
        assert_same_run(sweep / "trial-0000" / f"seed={seed}", alone / str(seed))
        assert json.loads((alone / str(seed) / "summary.json").read_text())["cvae_reused"] is True
    # The study cannot be continued on other seeds: one line, before anything is trained or written.
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if "cvae_cache" not in p.parts)
    again = [a if a != "seed=0" else "seed=5" for a in args] + [f"hydra.sweeper.study_name={name}",
                                                                 "hydra.sweeper.n_trials=2"]
    done = command(train_main, *again, cwd=tmp_path, env=env_of(tmp_path))
    assert done.code == 2 and len(done.err_lines) == 1, done.err[-3000:]
    assert "trains every trial on seeds 0, 1, 2; this command on seeds 5, 6, 7" in done.err
    after = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if "cvae_cache" not in p.parts)
    assert after == before
    assert len(optuna.load_study(study_name=name, storage=f"sqlite:///{sweep / 'optuna.db'}").trials) == 1


def test_bad_settings_of_a_seeds_search_are_refused_in_one_line_before_anything_is_written(tmp_path, command):
    data = data_file(tmp_path)
    for extra, words in [
        (["hydra.sweeper.objective_aggregate=lcb"], "needs hydra.sweeper.seeds_per_trial >= 2"),
        (["hydra.sweeper.seeds_per_trial=2", "hydra.sweeper.objective_aggregate=median"],
         "'hydra.sweeper.objective_aggregate' must be one of mean, lcb"),
        (["hydra.sweeper.seeds_per_trial=2", "hydra.sweeper.confidence=1.5"], "'hydra.sweeper.confidence'"),
        (["hydra.sweeper.seeds_per_trial=0"], "'hydra.sweeper.seeds_per_trial' must be >= 1"),
        (["hydra.sweeper.seeds_per_trial=2", "seed=0,1"], "search parameter 'seed'"),
    ]:
        done = command(train_main, *search_args(data, f"hydra.sweep.dir={tmp_path / 'search'}", *extra),
                       cwd=tmp_path, env=env_of(tmp_path))
        assert done.code == 2 and len(done.err_lines) == 1 and words in done.err, (extra, done.err[-2000:])
        assert not (tmp_path / "search").exists()


# ---- the Figure 6 row as a study; TPE; launchers (slow) -----------------------------------------------
@pytest.mark.slow
def test_a_grid_study_reproduces_the_figure6_sweeps_runs_and_its_rerun_command_runs(tmp_path, command):
    """`choice(0.5, 1, 2, 3)` on seeds 0, 1, 2 against `+sweep=figure6` narrowed to the dataset: the same
    seeds, the same CVAEs (each trained once, by whichever ran first), the same numbers."""
    data, sweep = data_file(tmp_path), tmp_path / "search"
    args = search_args(data, f"hydra.sweep.dir={sweep}", "hydra.sweeper.seeds_per_trial=3",
                       "hydra/sweeper/sampler=grid", "policy.max_latent_action=choice(0.5,1,2,3)",
                       "hydra.sweeper.n_trials=4", "hydra/sweeper/pruner=none",
                       "hydra.sweeper.objective_aggregate=lcb")
    done = command(train_main, *args, cwd=tmp_path, env=env_of(tmp_path))
    assert done.code == 0, done.err[-3000:]
    grid = tmp_path / "figure6"
    done = command(train_main, "-m", "+sweep=figure6", "experiment=debug", "dataset=hopper-medium",
                   f"dataset.path={data}", "eval.episodes=1", "seed=0,1,2", f"hydra.sweep.dir={grid}",
                   cwd=tmp_path, env=env_of(tmp_path))
    assert done.code == 0, done.err[-3000:]
    study = optuna.load_study(study_name=optuna.get_all_study_names(f"sqlite:///{sweep / 'optuna.db'}")[0],
                              storage=f"sqlite:///{sweep / 'optuna.db'}")
    assert sorted(t.params["policy.max_latent_action"] for t in study.trials) == [0.5, 1, 2, 3]
    runs = {}
    for path in grid.rglob("summary.json"):
        s = json.loads(path.read_text())
        runs[(s["max_latent_action"], s["seed"])] = path.parent
    assert len(runs) == 12
    for t in study.trials:
        mla = t.params["policy.max_latent_action"]
        for seed in (0, 1, 2):
            assert_same_run(sweep / f"trial-{t.number:04d}" / f"seed={seed}", runs[(float(mla), seed)])
        values = [t.user_attrs[f"plas_seed{s}"] for s in (0, 1, 2)]
        assert t.value == pytest.approx(aggregate(values, "lcb", 0.9)["value"], rel=1e-12)
    # 3 CVAEs in all (one per seed): the cache holds nothing else
    assert len(list((tmp_path / "cvae_cache").glob("cvae-*.pt"))) == 3
    # the printed command reruns the winner on fresh seeds
    rerun = shlex.split(done_rerun_line(sweep))
    assert rerun[:2] == ["plas", "-m"] and rerun[-1] == "seed=3,4,5"
    done = command(train_main, *rerun[1:], f"hydra.sweep.dir={tmp_path / 'fresh'}", cwd=tmp_path,
                   env=env_of(tmp_path))
    assert done.code == 0, done.err[-3000:]
    fresh = [json.loads(p.read_text()) for p in (tmp_path / "fresh").rglob("summary.json")]
    assert sorted(s["seed"] for s in fresh) == [3, 4, 5] and {s["status"] for s in fresh} == {"completed"}


def done_rerun_line(sweep: Path) -> str:
    return yaml.safe_load((sweep / "best.yaml").read_text())["rerun_on_fresh_seeds"]


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["joblib", "submitit_local"])
def test_tpe_trials_of_two_seeds_through_another_launcher(tmp_path, command, launcher):
    data, sweep = data_file(tmp_path), tmp_path / "search"
    extra = ["hydra.launcher.n_jobs=2"] if launcher == "joblib" else ["hydra.launcher.timeout_min=10"]
    args = search_args(data, f"hydra.sweep.dir={sweep}", "hydra.sweeper.seeds_per_trial=2",
                       f"hydra/launcher={launcher}", *extra, "hydra.sweeper.n_jobs=2",
                       "hydra.sweeper.n_trials=2",
                       "hydra/sweeper/pruner=none", "hydra.sweeper.sampler.seed=0")
    done = command(train_main, *args, cwd=tmp_path, env=env_of(tmp_path))
    assert done.code == 0, done.err[-3000:]
    study = optuna.load_study(study_name=optuna.get_all_study_names(f"sqlite:///{sweep / 'optuna.db'}")[0],
                              storage=f"sqlite:///{sweep / 'optuna.db'}")
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 2
    for t in study.trials:
        assert 0.25 <= t.params["policy.max_latent_action"] <= 3.0
        assert len(t.intermediate_values) == 2  # the members' aggregate, reported from the launcher's workers
        values = [json.loads((sweep / f"trial-{t.number:04d}" / f"seed={s}" / "summary.json").read_text())
                  ["final_normalized_score"] for s in (0, 1)]
        assert t.value == pytest.approx(sum(values) / 2, rel=1e-12)
    if launcher == "submitit_local":
        assert list(sweep.rglob(".submitit"))


@pytest.mark.slow
def test_a_real_three_seed_trial_is_pruned_on_its_aggregate_with_every_member(tmp_path, command):
    # a threshold far above any score, judged from evaluation 1: the trial stops there, all members with it
    data, sweep = data_file(tmp_path), tmp_path / "search"
    args = search_args(data, f"hydra.sweep.dir={sweep}", "hydra.sweeper.seeds_per_trial=3",
                       "hydra/sweeper/sampler=grid", "policy.max_latent_action=choice(1)",
                       "hydra.sweeper.n_trials=1", "hydra/sweeper/pruner=threshold",
                       "hydra.sweeper.pruner.lower=1e6", "hydra.sweeper.pruner.n_warmup_steps=1")
    done = command(train_main, *args, cwd=tmp_path, env=env_of(tmp_path))
    assert done.code == 0, done.err[-3000:]
    study = optuna.load_study(study_name=optuna.get_all_study_names(f"sqlite:///{sweep / 'optuna.db'}")[0],
                              storage=f"sqlite:///{sweep / 'optuna.db'}")
    [trial] = study.trials
    assert trial.state == TrialState.PRUNED
    scores = []
    for seed in (0, 1, 2):
        member = sweep / "trial-0000" / f"seed={seed}"
        s = json.loads((member / "summary.json").read_text())
        assert s["status"] == "pruned" and s["policy_steps_done"] == 25 and "ThresholdPruner" in s["error"]
        [row] = evals(member)
        scores.append(row["normalized_score"])
    assert trial.intermediate_values == {1: pytest.approx(sum(scores) / 3, rel=1e-12)}
    assert "no completed trial yet" in done.out and not (sweep / "best.yaml").exists()
