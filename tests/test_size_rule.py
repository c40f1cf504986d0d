"""`cvae.size_rule: appendix` (`network=by-size`): the CVAE width from the data's size by the appendix's rule,
counted in the files' rows; the digest of settings without the rule is what it was before the key existed."""

from __future__ import annotations

import json

from conftest import write_d4rl_file

from plas.cli.batched import main as batched_main
from plas.cli.train import main as train_main
from plas.config import compose, settings_digest  # (plas.config registers the schema compose reads)
from plas.config_tree import ADDED_LATER
from plas.train.prepare import LARGE_DATA, appendix_cvae_width, dataset_rows


def test_the_rule_at_its_threshold():
    assert LARGE_DATA == 1_000_000
    assert appendix_cvae_width(999_999) == [128, 128]
    assert appendix_cvae_width(1_000_000) == [750, 750]
    assert appendix_cvae_width(2_000_000) == [750, 750]


def test_rows_are_the_files_rows_not_the_qlearning_transitions(tmp_path):
    a = write_d4rl_file(tmp_path / "a.hdf5", n=300, episode_len=50)
    b = write_d4rl_file(tmp_path / "b.hdf5", n=200, episode_len=50)
    assert dataset_rows([str(a), str(b)], transitions=490) == 500
    assert dataset_rows([str(tmp_path / "minari-folder")], transitions=77) == 77  # not an HDF5 file


def test_a_key_added_later_counts_in_the_digest_only_when_set():
    assert ADDED_LATER == {"cvae.size_rule": None}
    plain = compose(["dataset=hopper-medium"])
    # the digest of the default settings, recorded before cvae.size_rule existed (main 5ece711)
    assert settings_digest(plain) == "4011c06376fda289"
    assert settings_digest(compose(["dataset=hopper-medium", "network=by-size"])) != settings_digest(plain)


def test_a_run_and_batched_members_train_the_width_the_rule_picks(tmp_path, command):
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=400, episode_len=100)
    common = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=1",
              "network=by-size", "cvae.steps=20", "policy.steps=20", "eval.every=10"]
    env = {"PLAS_CVAE_CACHE": tmp_path / "cache", "PLAS_DATA_DIR": tmp_path / "data"}
    done = command(train_main, *common, f"hydra.run.dir={tmp_path / 'one'}", env=env)
    assert done.code == 0, done.err
    assert "cvae.size_rule=appendix: 400 transitions in the data, so cvae.hidden=[128, 128]" in done.out
    one = json.loads((tmp_path / "one" / "summary.json").read_text())
    assert one["cvae_hidden"] == [128, 128] and one["status"] == "completed"
    # the CVAE is (128, 128), not the debug experiment's (32, 32)
    cached = list((tmp_path / "cache").glob("cvae-*.pt"))
    assert len(cached) == 1 and one["cvae_key"] in cached[0].name
    done = command(batched_main, "--members", "seed=0,1", "--out", tmp_path / "members", *common,
                   prog="plas-batched", env=env)
    assert done.code == 0, done.err
    members = [json.loads((tmp_path / "members" / k / "summary.json").read_text()) for k in ("0", "1")]
    assert [m["cvae_hidden"] for m in members] == [[128, 128]] * 2
    # member 0 is the single run's seed: the same settings digest, the same cached CVAE
    assert members[0]["settings_digest"] == one["settings_digest"] and members[0]["cvae_reused"]
    assert members[0]["cvae_key"] == one["cvae_key"]
