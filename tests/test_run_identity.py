"""Run identity and provenance (settings digest, data fingerprint, CVAE key, code and packages) and the
decoder baseline that every run records in summary.json."""

import hashlib
import json
import os
import subprocess

import numpy as np
import pytest
import torch
from conftest import REPO, write_d4rl_file

from plas.algo.networks import CVAE, DecoderPolicy
from plas.cli.train import main as train_main
from plas.config import compose, settings_digest
from plas.files import read_json
from plas.train import provenance
from plas.train.run_dir import configuration


def digest(*overrides):
    return settings_digest(compose(["dataset=hopper-medium", *overrides]))


def test_digest_ignores_the_seed_and_output_only_settings():
    base = digest()
    for same in ("seed=3", "log.every=7", "checkpoint.every=9", "cvae_cache_dir=/x", "data_dir=/y",
                 "dataset.path=/z.hdf5", "device=cpu", "flush_denormals=false", "policy.impl=reference",
                 "cvae.impl=reference"):
        assert digest(same) == base, same


def test_digest_changes_with_every_setting_of_the_result():
    base = digest()
    changed = [
        "policy.steps=50",
        "cvae.steps=50",
        "policy.max_latent_action=0.5",
        "perturbation.epsilon=0.05",
        "eval.episodes=3",
        "policy.lmbda=0.75",
        "network=small",
        "experiment=debug",
        "cvae.lr=0.001",
    ]
    digests = {digest(c) for c in changed}
    assert base not in digests and len(digests) == len(changed)
    assert settings_digest(compose(["dataset=hopper-medium-replay"])) != base


def test_digest_can_leave_out_a_sweeps_axes():
    a = compose(["dataset=hopper-medium", "seed=0", "policy.max_latent_action=1"])
    b = compose(["dataset=hopper-medium", "seed=2", "policy.max_latent_action=3"])
    assert settings_digest(a) != settings_digest(b)
    assert settings_digest(a, ["policy.max_latent_action"]) == settings_digest(
        b, ["policy.max_latent_action"]
    )


def test_decoder_policy_is_the_decoder_at_the_prior_mean():
    torch.manual_seed(0)
    cvae = CVAE(4, 2, 3, [8, 8], max_action=1.5)
    s = torch.randn(5, 4)
    expected = cvae.decode(s, torch.zeros(5, 3))
    assert torch.equal(DecoderPolicy(cvae)(s), expected)
    assert expected.abs().max() <= 1.5


def test_configuration_needs_both_identity_fields():
    assert configuration({"settings_digest": "a", "data_fingerprint": "b"}) == "a/b"
    assert configuration({"settings_digest": "a"}) is None
    assert configuration({"settings_digest": 3, "data_fingerprint": "b"}) is None


def test_summary_records_identity_provenance_and_the_decoder_baseline(tmp_path, plas_env, command):
    """Three runs of plas's main() in-process, as the console script calls it."""
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=400, episode_len=100)
    common = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=2"]

    def run(name, *extra):
        done = command(train_main, *common, *extra, f"hydra.run.dir={tmp_path / name}",
                       env={k: plas_env[k] for k in ("PLAS_CVAE_CACHE", "PLAS_DATA_DIR")})
        assert done.code == 0, done.err[-2000:]
        return done.out, json.loads((tmp_path / name / "summary.json").read_text())

    out, s = run("a")
    assert s["settings_digest"] == settings_digest(compose(common)) and len(s["data_fingerprint"]) == 32
    assert s["seed"] == 0 and len(s["cvae_key"]) == 20
    assert s["eval_csv_sha256"] == hashlib.sha256((tmp_path / "a" / "eval.csv").read_bytes()).hexdigest()
    p = s["provenance"]
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:
        assert p["git_commit"] == head.stdout.strip() and isinstance(p["git_dirty"], bool)
    assert p["command"][1:] == [*common, f"hydra.run.dir={tmp_path / 'a'}"]
    assert p["packages"]["torch"] == torch.__version__ and p["packages"]["numpy"] == np.__version__
    assert set(p["packages"]) >= {"plas", "gymnasium", "mujoco", "hydra-core", "optuna"}
    assert p["host"] and p["device"].startswith("cpu") and p["started_at"] <= p["ended_at"]

    base = s["decoder_baseline"]
    assert base["episodes"] == 2 and len(base["returns"]) == 2 and base["reused"] is False
    assert base["return_mean"] == pytest.approx(np.mean(base["returns"]))
    lo, hi = -20.272305, 3234.3
    assert base["normalized_score"] == pytest.approx(100 * (base["return_mean"] - lo) / (hi - lo))
    # (read_json checks and drops its checksum)
    assert read_json(tmp_path / "a" / "decoder_baseline.json") == base
    assert "decoder baseline (z = 0):" in out and "policy, final evaluation:" in out

    # Another seed: another identity; the same settings and data: the same configuration.
    _, s2 = run("b", "seed=1")
    assert configuration(s2) == configuration(s) and s2["cvae_key"] != s["cvae_key"]
    # A run reusing the CVAE reuses its evaluation: the same numbers, not evaluated again.
    out3, s3 = run("c", "policy.max_latent_action=0.5")
    assert s3["cvae_reused"] is True and s3["settings_digest"] != s["settings_digest"]
    assert s3["decoder_baseline"] == {**base, "reused": True} and "cached with the CVAE" in out3


def test_the_git_provenance_never_writes_the_checkouts_index(tmp_path, monkeypatch):
    """`git status` refreshes a stale index (writing .git/index.lock, which a run killed or out of disk
    meanwhile leaves behind, blocking the user's git): the provenance asks without the optional locks."""
    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "a.txt").write_text("a")
    git("add", "a.txt")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "a")
    # its stat data no longer match the index: a refresh would rewrite it
    os.utime(tmp_path / "a.txt", (1, 1))
    index = (tmp_path / ".git" / "index").read_bytes()
    monkeypatch.setattr(provenance, "SOURCE_DIR", tmp_path)
    assert provenance._git("status", "--porcelain", "--untracked-files=no") == ""
    assert (tmp_path / ".git" / "index").read_bytes() == index
