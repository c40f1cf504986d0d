"""End-to-end: the real `plas` command on a tiny D4RL-layout file written by the test."""

import csv
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import PLAS, write_d4rl_file
from omegaconf import OmegaConf

from plas.cli.train import main as train_main


def run_plas(args, env, check=True):
    proc = subprocess.run(PLAS + list(args), env=env, capture_output=True, text=True, timeout=300)
    if check and proc.returncode != 0:
        raise AssertionError(
            f"plas failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
        )
    return proc


def outputs(plas_env: dict) -> dict:
    """The variables of plas_env that place a command's outputs (for a command called in-process)."""
    return {k: plas_env[k] for k in ("PLAS_CVAE_CACHE", "PLAS_DATA_DIR")}


def test_run_writes_its_files_and_a_second_run_reuses_the_cvae(tmp_path, plas_env, command):
    """The first run is the real command; the second, plas's main() in-process."""
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=400, episode_len=100)
    common = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=2"]
    run1, run2 = tmp_path / "run1", tmp_path / "run2"
    out1 = run_plas(common + [f"hydra.run.dir={run1}"], plas_env)
    assert "CVAE phase: trained and cached" in out1.stdout
    assert f"results in {run1}" in out1.stdout

    for name in (".hydra/config.yaml", ".hydra/overrides.yaml", "eval.csv", "train_log.jsonl", "summary.json",
                 "checkpoints/policy.pt", "checkpoints/final_policy.pt"):
        assert (run1 / name).is_file(), name
    # the run's console log only: no Hydra job log (train.log), empty or not, in the run or where it started
    assert [p.name for p in tmp_path.rglob("*.log")] == ["console.log"]
    rows = list(csv.DictReader(open(run1 / "eval.csv")))
    assert [int(r["step"]) for r in rows] == [25, 50]
    assert set(rows[0]) >= {"step", "return_mean", "return_std", "normalized_score"}
    s1 = json.loads((run1 / "summary.json").read_text())
    for key in ("dataset", "seed", "max_latent_action", "epsilon", "status", "final_return",
                "final_normalized_score", "cvae_reused", "wall_seconds"):
        assert key in s1, key
    assert s1["status"] == "completed" and s1["cvae_reused"] is False and s1["dataset"] == "hopper-medium"
    assert s1["final_return"] == pytest.approx(float(rows[-1]["return_mean"]))
    lo, hi = -20.272305, 3234.3
    assert s1["final_normalized_score"] == pytest.approx(100 * (s1["final_return"] - lo) / (hi - lo))
    log = [json.loads(x) for x in (run1 / "train_log.jsonl").read_text().splitlines()]
    assert {r["phase"] for r in log} == {"cvae", "policy"}
    assert all("train/cvae_loss" in r for r in log if r["phase"] == "cvae")
    assert all("train/critic_loss" in r and "train/actor_loss" in r for r in log if r["phase"] == "policy")

    # Same data, CVAE settings and seed, different policy settings: the CVAE comes from the cache.
    out2 = command(train_main, *common, "perturbation.epsilon=0.05", "policy.max_latent_action=1.0",
                   f"hydra.run.dir={run2}", env=outputs(plas_env))
    assert out2.code == 0, out2.err[-3000:]
    assert "reusing cached CVAE" in out2.out
    s2 = json.loads((run2 / "summary.json").read_text())
    assert s2["cvae_reused"] is True and s2["cvae_key"] == s1["cvae_key"]
    assert s2["epsilon"] == 0.05 and s2["max_latent_action"] == 1.0
    assert len(list(Path(plas_env["PLAS_CVAE_CACHE"]).glob("cvae-*.pt"))) == 1


@pytest.mark.slow  # tests/test_faults_interrupt.py's default tests kill and resume real runs too
def test_a_killed_run_resumes_from_its_checkpoint_to_the_same_result(tmp_path, plas_env):
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=300)
    common = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=1",
              "policy.steps=100", "eval.every=50", "checkpoint.every=10"]
    full = tmp_path / "full"
    run_plas(common + [f"hydra.run.dir={full}"], plas_env)
    # The same command, killed (SIGKILL: no chance to clean up) once the policy phase has checkpointed.
    run = tmp_path / "run"
    proc = subprocess.Popen(PLAS + common + [f"hydra.run.dir={run}"], env=plas_env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    while not (run / "checkpoints" / "policy.pt").is_file() and proc.poll() is None:
        time.sleep(0.002)
    proc.kill()
    proc.wait()
    assert json.loads((run / "summary.json").read_text())["status"] == "running"
    out = run_plas(common + [f"hydra.run.dir={run}"], plas_env)
    step = int(out.stdout.split("policy phase: resuming from step ")[1].split()[0])
    assert 10 <= step < 100 and step % 10 == 0
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "completed" and s["policy_steps_done"] == 100
    # the same random streams: the resumed run is the uninterrupted one, to the bit
    def evals(d):
        return [
            {k: v for k, v in row.items() if k != "wall_seconds"}
            for row in csv.DictReader(open(d / "eval.csv"))
        ]

    assert evals(run) == evals(full) and len(evals(run)) == 2
    mine, theirs = (torch.load(d / "checkpoints" / "final_policy.pt") for d in (run, full))
    assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)
    rows = [json.loads(x) for x in (run / "train_log.jsonl").read_text().splitlines()]
    policy = [(r["step"], r["train/critic_loss"]) for r in rows if r["phase"] == "policy"]
    assert policy == [(r["step"], r["train/critic_loss"]) for r in
                      (json.loads(x) for x in (full / "train_log.jsonl").read_text().splitlines())
                      if r["phase"] == "policy"]  # no row twice, none lost
    # and a completed run directory is skipped, not trained again
    again = run_plas(common + [f"hydra.run.dir={run}"], plas_env)
    assert "already completed" in again.stdout


@pytest.mark.parametrize(
    "args,message",
    [
        (
            ["dataset=hopper-medium", "dataset.path=/nonexistent/file.hdf5"],
            "file not found: /nonexistent/file.hdf5",
        ),
        (["dataset=hopper-medium", "policy.max_latent_action=-1"], "'policy.max_latent_action' must be > 0"),
        (["dataset=walker2d-medium", "DATA"], "has obs size 11, but dataset.obs_dim is 17"),
        (
            ["dataset=walker2d-medium", "DATA", "dataset.obs_dim=null", "dataset.action_dim=null"],
            "but env 'Walker2d-v5' has 17/6",
        ),
        (
            ["dataset=hopper-medium", "DATA", "device=cpu", "cvae.cuda_graph=true"],
            "setting 'cvae.cuda_graph' is true but the run is on cpu (CUDA graphs need device=cuda)",
        ),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, plas_env, command, args, message):
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=100)
    args = [f"dataset.path={data}" if a == "DATA" else a for a in args]
    run = tmp_path / "run"
    done = command(train_main, "experiment=debug", f"hydra.run.dir={run}", *args, env=outputs(plas_env))
    assert done.code == 2, done.err
    err = done.err_lines
    assert len(err) == 1 and err[0].startswith("plas: error: ") and message in err[0], done.err
    assert not run.exists()
    assert not Path(plas_env["PLAS_CVAE_CACHE"]).exists()


def test_unknown_dataset_is_refused(plas_env, tmp_path, command):
    done = command(
        train_main, "dataset=hopper-nonsense", f"hydra.run.dir={tmp_path / 'r'}", env=outputs(plas_env)
    )
    assert done.code != 0 and "hopper-nonsense" in done.err


def test_cfg_job_prints_resolved_settings(command):
    done = command(train_main, "--cfg", "job", "--resolve", "dataset=halfcheetah-medium-expert")
    assert done.code == 0, done.err
    assert "name: halfcheetah-medium-expert" in done.out and "max_latent_action: 0.5" in done.out


@pytest.mark.parametrize("spelling", [["--cfg", "hydra"], ["-c", "hydra"], ["--cfg=hydra"]])
def test_cfg_hydra_resolve_resolves_the_run_dir_against_the_settings(command, spelling):
    """hydra.run.dir names the dataset (`${dataset.name}`): Hydra alone cannot resolve it from the hydra node,
    plas resolves it against the run's settings and prints only the hydra node."""
    done = command(train_main, *spelling, "--resolve", "dataset=hopper-medium-replay", "seed=3")
    assert done.code == 0, done.err
    printed = OmegaConf.create(done.out)
    assert list(printed) == ["hydra"]
    assert re.fullmatch(r"outputs/runs/hopper-medium-replay/[0-9_-]+_seed3", printed.hydra.run.dir)
    unresolved = command(train_main, *spelling, "dataset=hopper-medium-replay")  # as Hydra prints it
    assert "dir: outputs/runs/${dataset.name}/" in unresolved.out


def test_console_script_is_installed(plas_env):
    script = shutil.which("plas", path=str(Path(sys.executable).parent))
    assert script, "the `plas` console script is not installed next to this interpreter"
    proc = subprocess.run([script, "--help"], env=plas_env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "dataset" in proc.stdout


# Slow: two whole runs; tests/test_perf_fastpaths.py checks fast = reference step by step in the default run
@pytest.mark.slow
def test_reference_and_fast_implementations_give_the_same_run(tmp_path, plas_env):
    """`cvae.impl=reference policy.impl=reference` (the readable plas.algo.plas) and the default fast kernels
    train the same run: every logged loss and every evaluation agree to float32 rounding."""
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=400, episode_len=100)
    common = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=2",
              "perturbation.epsilon=0.05"]
    runs = {}
    for impl in ("fast", "reference"):
        run_dir = tmp_path / impl
        run_plas(common + [f"cvae.impl={impl}", f"policy.impl={impl}", f"hydra.run.dir={run_dir}"], plas_env)
        log = [json.loads(x) for x in (run_dir / "train_log.jsonl").read_text().splitlines()]
        evals = list(csv.DictReader(open(run_dir / "eval.csv")))
        runs[impl] = (log, evals, json.loads((run_dir / "summary.json").read_text()))
    (log_f, evals_f, s_f), (log_r, evals_r, s_r) = runs["fast"], runs["reference"]
    assert s_f["status"] == s_r["status"] == "completed"
    assert s_f["cvae_key"] != s_r["cvae_key"]  # each implementation trained its own CVAE (not reused)
    assert [(r["phase"], r["step"]) for r in log_f] == [(r["phase"], r["step"]) for r in log_r]
    for a, b in zip(log_f, log_r, strict=True):
        for key in a:
            if key.startswith("train/"):
                assert a[key] == pytest.approx(b[key], rel=1e-4, abs=1e-5), (a["phase"], a["step"], key)
    assert [r["step"] for r in evals_f] == [r["step"] for r in evals_r]
    for a, b in zip(evals_f, evals_r, strict=True):
        assert float(a["return_mean"]) == pytest.approx(float(b["return_mean"]), rel=1e-3, abs=1e-3)


def test_help_lists_the_groups_the_main_settings_and_every_command(command):
    import tomllib

    done = command(train_main, "--help")
    assert done.code == 0, done.err
    out = done.out
    assert "experiment: debug, original-code, quickstart, robot" in out and "sweep: figure6" in out
    assert "policy.max_latent_action" in out and "plas -sc install=bash" in out
    scripts = tomllib.loads((Path(__file__).parent.parent / "pyproject.toml").read_text())["project"][
        "scripts"
    ]
    for name in scripts:
        assert f"  {name} " in out or name == "plas", name


def test_tilde_in_a_path_setting_is_the_home_directory(tmp_path, plas_env, command):
    home = tmp_path / "home"
    data = write_d4rl_file(home / "data" / "hopper_tiny.hdf5", n=400, episode_len=100)
    run = tmp_path / "run"
    bare = command(
        train_main,
        "experiment=debug",
        "dataset=hopper-medium",
        "dataset.path=~/data/hopper_tiny.hdf5",
        cwd=tmp_path,
        env={**outputs(plas_env), "HOME": home},
    )
    assert bare.code == 2 and bare.err_lines == [
        "plas: error: cannot parse override 'dataset.path=~/data/hopper_tiny.hdf5': ~ must be quoted: "
        "'dataset.path=\"~/data/hopper_tiny.hdf5\"' (or write $HOME/...)"]
    done = command(
        train_main,
        "experiment=debug",
        "dataset=hopper-medium",
        'dataset.path="~/data/hopper_tiny.hdf5"',
        "eval.episodes=0",
        'cvae_cache_dir="~/cache"',
        f"hydra.run.dir={run}",
        cwd=tmp_path,
        env={**outputs(plas_env), "HOME": home},
    )
    assert done.code == 0, done.err[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["dataset_files"] == [str(data)]
    assert list((home / "cache").glob("cvae-*.pt"))
