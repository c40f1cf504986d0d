"""Experiment tracking (`logger=`): the group composes and stays out of the digest, a missing package is
refused before anything is written, a failing tracker is dropped without failing the run; and real runs (a
`plas -m` sweep, plas-batched's members) read back with each library's own reader: TensorBoard's
EventAccumulator, MLflow's client, and W&B's `wandb leet inspect` of an offline run's .wandb log."""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import PLAS, write_d4rl_file

from plas.config import SettingError, check_overrides, compose, settings_digest, validate
from plas.train.tracking import TRACKING, Identity, Tracking, file_store, flat_settings

TRACKERS = ("tensorboard", "mlflow", "wandb")
INSTALLED = [name for name in TRACKERS if importlib.util.find_spec(name) is not None]
# CI installs `all` (the `tracking` extra with it): there a missing package fails these tests instead of
# skipping
REQUIRED = os.environ.get("PLAS_REQUIRE_EXTRAS") == "1"


def need(name: str) -> None:
    if name not in INSTALLED:
        if REQUIRED:
            pytest.fail(f"{name} is not installed but PLAS_REQUIRE_EXTRAS=1 (pip install -e '.[tracking]')")
        pytest.skip(f"{name} is not installed (the tracking extra: pip install -e '.[tracking]')")


def quiet_env(home: Path) -> dict:
    """Trackers' own files (W&B's settings and logs, MLflow's installation id) under `home`, and no network:
    W&B offline without error reports, MLflow without telemetry."""
    env = {"WANDB_CONFIG_DIR": home / "wandb-config", "WANDB_CACHE_DIR": home / "wandb-cache",
           "WANDB_DATA_DIR": home / "wandb-data", "WANDB_ARTIFACT_DIR": home / "wandb-artifacts",
           "WANDB_ERROR_REPORTING": "false", "WANDB_MODE": "offline", "XDG_CONFIG_HOME": home / "config",
           "MLFLOW_DISABLE_TELEMETRY": "true", "DO_NOT_TRACK": "true", "MLFLOW_ALLOW_FILE_STORE": "true"}
    return {k: str(v) for k, v in env.items()}


# ---- the settings ------------------------------------------------------------------------------------------
def test_the_logger_group_composes_refuses_typos_and_stays_out_of_the_digest():
    assert not any(compose([]).logger[name].enabled for name in TRACKERS)  # csv: the run's files only
    both = compose(["logger=[tensorboard,mlflow]"]).logger
    assert both.tensorboard.enabled and both.mlflow.enabled and not both.wandb.enabled
    assert compose(["logger=wandb"]).logger.wandb.mode == "offline"
    assert settings_digest(compose([])) == settings_digest(
        compose(["logger=[tensorboard,mlflow,wandb]", "logger.group=g", "logger.wandb.mode=online"]))
    check_overrides(["logger=[tensorboard,wandb]", "logger=mlflow", "logger.mlflow.tracking_uri=sqlite:///m.db"])
    for bad, line in [
        ("logger=[tensorbord]", "unknown logger 'tensorbord' (did you mean 'tensorboard'?)"),
        (
            "logger.wandb.mode=onlin",
            "setting 'logger.wandb.mode' must be offline, online, shared or disabled, got 'onlin'",
        ),
        (
            "logger.mlflow.tracking_ur=x",
            "unknown setting 'logger.mlflow.tracking_ur' (did you mean 'logger.mlflow.tracking_uri'?)",
        ),
    ]:
        with pytest.raises(SettingError) as e:
            check_overrides([bad])
        assert str(e.value) == line


def test_a_tracker_whose_package_is_missing_is_refused_before_the_run(monkeypatch):
    cfg = compose(["logger=mlflow", "dataset=hopper-medium"])
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "mlflow" else real(name, *a)
    )
    with pytest.raises(SettingError) as e:
        validate(cfg)
    assert str(e.value) == (
        "setting 'logger.mlflow.enabled' needs the mlflow package, which is not installed "
        "(pip install -e '.[tracking]')"
    )


def test_flat_settings_and_the_names_of_a_run_in_a_group_and_alone(tmp_path):
    assert flat_settings({"policy": {"tau": 0.005, "hidden": [4, 4]}, "dataset": {"sources": [{"path": "a"}]},
                          "seed": 0}) == {"policy.tau": 0.005, "policy.hidden": "[4, 4]",
                                          "dataset.sources.0.path": "a", "seed": 0}
    cfg = compose(["dataset=hopper-medium"])
    job = Identity(cfg, tmp_path / "figure6" / "hopper-medium" / "seed=0", "d", "f", tmp_path / "figure6")
    assert (job.group, job.name) == ("figure6", "hopper-medium/seed=0")
    assert (
        job.flat["policy.tau"] == 0.005 and job.flat["settings_digest"] == "d" and "hydra" not in job.settings
    )
    alone = Identity(cfg, tmp_path / "runs" / "2026-01-01_00-00-00_seed0", "d", "f", None)
    assert (alone.group, alone.name) == (None, "2026-01-01_00-00-00_seed0")
    named = Identity(compose(["logger.group=paper"]), tmp_path / "s" / "0", "d", "f", tmp_path / "s")
    assert (named.group, named.name) == ("paper", "0")
    # a sweep's store: its directory
    assert file_store(None, job) == (tmp_path / "figure6" / "mlruns").resolve()
    assert file_store(None, alone) == (tmp_path / "runs" / "2026-01-01_00-00-00_seed0" / "mlruns").resolve()
    assert (
        file_store((tmp_path / "m").as_uri(), job) == file_store(str(tmp_path / "m"), job) == tmp_path / "m"
    )
    assert file_store("sqlite:///m.db", job) is None and file_store("http://host:5000", job) is None
    assert file_store("databricks", job) is None


class Recorder:
    name = "recorder"

    def __init__(self, fail_on: str | None = None):
        self.calls, self.fail_on = [], fail_on

    def log(self, metrics, step, axis):
        if self.fail_on == "log":
            raise ConnectionError("server went away\nsecond line")
        self.calls.append((axis, step, metrics))

    def finish(self, status):
        self.calls.append(("finish", status))


def test_every_tracker_gets_the_same_prefixed_metrics_and_a_failing_one_is_dropped(capsys):
    good, bad = Recorder(), Recorder(fail_on="log")
    tracking = Tracking([bad, good])
    tracking.log_train("cvae", 10, {"train/cvae_loss": 0.5})
    tracking.log_baseline({"return_mean": 20.0, "normalized_score": None})  # no reference returns: no score
    tracking.log_eval(25, {"return_mean": 30.0, "return_std": 1.0, "normalized_score": 2.0})
    tracking.finish(
        "completed", {"last_k_return": 30.0, "last_k_normalized_score": 2.0, "policy_steps_done": 50}
    )
    tracking.finish("completed", {})  # a second end does nothing
    assert good.calls == [
        ("cvae", 10, {"train/cvae_loss": 0.5}),
        ("policy", 0, {"eval/decoder_bc_return": 20.0}),
        ("policy", 25, {"eval/return": 30.0, "eval/return_std": 1.0, "eval/normalized_score": 2.0}),
        ("policy", 50, {"eval/last_k_return": 30.0, "eval/last_k_normalized_score": 2.0}),
        ("finish", "completed"),
    ]
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "[plas] logger.recorder: logging failed (ConnectionError: server went away); this tracker is "
        "off for the rest of the run (the run's own files are complete)"
    ]
    assert Tracking.open(compose([]), Path("/nonexistent"), "d", "f").trackers == []  # csv: nothing to open


# ---- real runs, read back ----------------------------------------------------------------------------------
def read_rows(run_dir: Path) -> tuple[list[dict], list[dict], dict, dict]:
    """eval.csv rows, train_log.jsonl rows, decoder_baseline.json, summary.json of a run directory."""
    evals = list(csv.DictReader(open(run_dir / "eval.csv")))
    log = [json.loads(line) for line in (run_dir / "train_log.jsonl").read_text().splitlines()]
    return (evals, log, json.loads((run_dir / "decoder_baseline.json").read_text()),
            json.loads((run_dir / "summary.json").read_text()))


def eval_points(evals: list[dict], column: str) -> list[tuple]:
    """(step, value) of an eval.csv column, as a tracker's read-back should give them."""
    return [(int(r["step"]), pytest.approx(float(r[column]))) for r in evals]


def log_points(log: list[dict], key: str, phase: str = "policy") -> list[tuple]:
    """(step, value) of a train_log.jsonl metric of one phase."""
    return [(r["step"], pytest.approx(r[key])) for r in log if r["phase"] == phase]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """A real two-job `plas -m` sweep (max latent action 1, 2; the second job reuses the first one's CVAE)
    with every installed tracker; its directory is named `tracked-sweep`."""
    if not INSTALLED:
        need("tensorboard")
    tmp = tmp_path_factory.mktemp("tracking")
    data = write_d4rl_file(tmp / "hopper.hdf5", n=400, episode_len=100)
    env = {**os.environ, "PLAS_CVAE_CACHE": str(tmp / "cache"), "PLAS_DATA_DIR": str(tmp / "datasets"),
           **quiet_env(tmp / "home")}
    out = tmp / "tracked-sweep"
    r = subprocess.run([*PLAS, "-m", "experiment=debug", "dataset=hopper-medium", f"dataset.path={data}",
                        "eval.episodes=1", "policy.max_latent_action=1,2", f"logger=[{','.join(INSTALLED)}]",
                        f"hydra.sweep.dir={out}"], env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "tracker is off" not in r.stderr
    return out


def test_tensorboard_event_files_hold_each_jobs_metrics_settings_and_digest(sweep):
    need("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    for job in ("0", "1"):
        evals, log, baseline, summary = read_rows(sweep / job)
        events = EventAccumulator(str(sweep / job / "tensorboard"))
        events.Reload()

        def scalars(tag):
            return [(e.step, e.value) for e in events.Scalars(tag)]  # noqa: B023 (read in this iteration)

        assert scalars("eval/return") == eval_points(evals, "return_mean")
        assert scalars("eval/normalized_score") == eval_points(evals, "normalized_score")
        assert scalars("train/critic_loss") == log_points(log, "train/critic_loss")
        assert scalars("eval/decoder_bc_return") == [(0, pytest.approx(baseline["return_mean"]))]
        assert scalars("eval/last_k_normalized_score") == [
            (50, pytest.approx(summary["last_k_normalized_score"]))
        ]
        cvae = [r for r in log if r["phase"] == "cvae"]
        assert (job == "0") == bool(cvae)  # the second job reused the CVAE: no CVAE phase to log
        if cvae:
            assert scalars("train/cvae_loss") == log_points(log, "train/cvae_loss", "cvae")
        hparams = plugin_data_pb2.HParamsPluginData.FromString(
            events.PluginTagToContent("hparams")["_hparams_/session_start_info"]).session_start_info.hparams
        assert hparams["settings_digest"].string_value == summary["settings_digest"]
        assert hparams["policy.max_latent_action"].number_value == float(job) + 1
        assert hparams["data_fingerprint"].string_value == summary["data_fingerprint"]
        text = events.Tensors("status/text_summary")[0].tensor_proto.string_val
        assert text == [b"completed"]


def test_mlflow_holds_the_sweep_as_one_experiment_of_its_jobs_runs(sweep, tmp_path, monkeypatch):
    need("mlflow")
    for key, value in quiet_env(tmp_path).items():
        monkeypatch.setenv(key, value)
    from mlflow.tracking import MlflowClient

    client = MlflowClient((sweep / "mlruns").as_uri())
    experiment = client.get_experiment_by_name("tracked-sweep")
    runs = {r.info.run_name: r for r in client.search_runs([experiment.experiment_id])}
    assert set(runs) == {"0", "1"}
    for job, run in runs.items():
        evals, log, baseline, summary = read_rows(sweep / job)
        assert run.info.status == "FINISHED" and run.data.tags["status"] == "completed"
        assert run.data.tags["settings_digest"] == summary["settings_digest"]
        assert run.data.params["policy.max_latent_action"] == str(float(job) + 1)
        assert run.data.params["policy.hidden"] == "[32, 32]" and run.data.params["seed"] == "0"

        def history(key):
            return [(m.step, m.value) for m in client.get_metric_history(run.info.run_id, key)]  # noqa: B023

        assert history("eval/return") == eval_points(evals, "return_mean")
        assert history("eval/normalized_score") == eval_points(evals, "normalized_score")
        assert history("train/actor_loss") == log_points(log, "train/actor_loss")
        assert history("eval/decoder_bc_normalized_score") == [
            (0, pytest.approx(baseline["normalized_score"]))
        ]
        saved = json.loads((sweep / job / TRACKING).read_text())["mlflow"]
        assert saved == {"tracking_uri": (sweep / "mlruns").resolve().as_uri(), "run_id": run.info.run_id}


def wandb_inspect(path: Path, env: dict, *flags: str) -> str:
    """W&B's own reader of an offline run's .wandb log: `wandb leet inspect --json` (one JSON object per
    record; with --summary, the run's state, latest metrics and config as one object; wandb >= 0.31, as the
    extra asks)."""
    wandb = shutil.which("wandb", path=str(Path(sys.executable).parent))
    r = subprocess.run([wandb, "leet", "inspect", "--json", *flags, str(path)], env={**os.environ, **env},
                       stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


def test_wandb_offline_run_files_hold_the_group_settings_and_metrics(sweep):
    need("wandb")
    env = quiet_env(sweep.parent / "home")
    for job in ("0", "1"):
        evals, log, baseline, summary = read_rows(sweep / job)
        (path,) = (sweep / job / "wandb").glob("offline-run-*/run-*.wandb")
        records = [json.loads(line) for line in wandb_inspect(path, env).splitlines() if line.strip()]
        (run,) = [r["run"] for r in records if r["type"] == "run"]
        assert (run["run_group"], run["display_name"], run["project"]) == ("tracked-sweep", job, "plas")
        config = run["config"]["update"]
        assert config["settings_digest"] == summary["settings_digest"]
        assert config["policy"]["max_latent_action"] == float(job) + 1
        rows = [r["history"]["item"] for r in records if r["type"] == "history"]
        def points(key):
            return [(row["policy_step"], row[key]) for row in rows if key in row]  # noqa: B023

        assert points("eval/return") == eval_points(evals, "return_mean")
        assert points("train/q1_mean") == log_points(log, "train/q1_mean")
        assert [row["eval/decoder_bc_return"] for row in rows if "eval/decoder_bc_return" in row] == [
            pytest.approx(baseline["return_mean"])]
        state = json.loads(wandb_inspect(path, env, "--summary"))
        assert (state["state"], state["exit_code"], state["summary"]["status"]) == (
            "finished",
            0,
            "completed",
        )
        assert state["summary"]["eval/normalized_score"] == pytest.approx(summary["final_normalized_score"])
        assert json.loads((sweep / job / TRACKING).read_text())["wandb"]["id"] == run["run_id"]


def test_batched_members_log_as_one_group_and_a_resumed_run_continues_its_mlflow_run(tmp_path, monkeypatch):
    need("tensorboard")
    need("mlflow")
    for key, value in quiet_env(tmp_path / "home").items():
        monkeypatch.setenv(key, value)
    monkeypatch.setenv("PLAS_CVAE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("PLAS_DATA_DIR", str(tmp_path / "datasets"))
    from mlflow.tracking import MlflowClient
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from plas.train.batched import compose_members, run_batched

    data = write_d4rl_file(tmp_path / "hopper.hdf5", n=400, episode_len=100)
    common = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=1",
              "logger=[tensorboard,mlflow]"]
    cfgs, members = compose_members(common, ["policy.max_latent_action=1,2"])
    out = tmp_path / "fig6"
    dirs = [out / str(k) for k in range(2)]
    assert [s["status"] for s in run_batched(cfgs, dirs, [common + m for m in members])] == ["completed"] * 2
    client = MlflowClient((out / "mlruns").as_uri())
    runs = {
        r.info.run_name: r for r in client.search_runs([client.get_experiment_by_name("fig6").experiment_id])
    }
    assert set(runs) == {"0", "1"}
    for k, d in enumerate(dirs):
        evals, log, _, summary = read_rows(d)
        events = EventAccumulator(str(d / "tensorboard"))
        events.Reload()
        assert [(e.step, e.value) for e in events.Scalars("eval/return")] == eval_points(evals, "return_mean")
        history = client.get_metric_history(runs[str(k)].info.run_id, "train/critic_loss")
        assert [(m.step, m.value) for m in history] == log_points(log, "train/critic_loss")
        assert runs[str(k)].data.tags["settings_digest"] == summary["settings_digest"]
    # Opening the trackers again in a run directory (a resumed run) continues its MLflow run.
    again = Tracking.open(cfgs[0], dirs[0], "d", "f", out)
    again.log_eval(75, {"return_mean": 1.0, "return_std": 0.0, "normalized_score": None})
    again.finish("completed", {})
    assert len(client.search_runs([client.get_experiment_by_name("fig6").experiment_id])) == 2
    assert client.get_metric_history(runs["0"].info.run_id, "eval/return")[-1].step == 75
