"""The source axis (conf/source): every (dataset, source) pair composes; a local source reads the file
plas-collect writes; runs record the same names the 33 former `-local` files did; the old spellings give the
new one; and pairs plas-collect cannot make are refused with one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import REPO, write_d4rl_file
from hydra.errors import MissingConfigException
from omegaconf import OmegaConf

from plas.cli.train import main as train_main
from plas.config import compose, config_context
from plas.data.collect.recipe import Plan, load_config
from plas.data.sources import load_transitions, old_dataset_spelling, source_files
from plas.data.transitions import DatasetError

DATASETS = sorted(p.stem for p in (REPO / "conf" / "dataset").glob("*.yaml"))
SOURCES = sorted(p.stem for p in (REPO / "conf" / "source").glob("*.yaml"))
ENVS = ("hopper", "halfcheetah", "walker2d")
LEVELS = ("random", "medium", "medium-replay", "expert", "medium-expert", "medium-expert-b")
# The names runs recorded with the 33 `-local` dataset files this axis replaced (analysis keys on them).
OLD_LOCAL = sorted([f"{e}-{lv}-local" for e in ENVS for lv in LEVELS] +
                   [f"{e}-{lv}-small-local" for e in ENVS for lv in LEVELS if lv != "medium-replay"])
DIMS = {"hopper": (11, 3), "halfcheetah": (17, 6), "walker2d": (17, 6)}


@pytest.fixture(scope="module")
def hydra_ready():
    with config_context():
        yield


def dataset_cfg(tmp_path, *overrides):
    return compose([*overrides, f"data_dir={tmp_path / 'data'}"]).dataset


def collect_out(tmp_path, env, level, size):
    """The file `plas-collect env=ENV level=LEVEL size=SIZE` writes (its own naming, conf/collect.yaml)."""
    return Plan(
        load_config({"env": env, "level": level, "size": size, "data_dir": str(tmp_path / "data")})
    ).out


def test_the_layout():
    assert SOURCES == ["d4rl", "local", "local-small"]
    assert not [d for d in DATASETS if d.endswith("-local")]
    assert {f"{e}-{lv}" for e in ENVS for lv in LEVELS} <= set(DATASETS)


@pytest.mark.parametrize("source", SOURCES)
def test_every_dataset_composes_with_every_source(hydra_ready, tmp_path, source):
    """Each pair composes; the local pairs plas-collect makes are exactly the 33 former files, with their
    names; every other local pair is refused, before any file is looked for, with one line naming the pair."""
    names = []
    for dataset in DATASETS:
        extra = {
            "minari": ["dataset.minari_id=mujoco/hopper/medium-v0"],
            "my-robot-task": ["dataset.path=/x.hdf5"],
        }
        ds = dataset_cfg(tmp_path, f"dataset={dataset}", f"source={source}", *extra.get(dataset, []))
        OmegaConf.resolve(ds)
        assert ds.source == source
        if source == "d4rl":
            assert ds.name and (ds.name == dataset or ds.env is None), dataset
            continue
        try:
            files = source_files(ds)
        except DatasetError as e:  # refused, or (no file made here) missing with the command that makes it
            msg = str(e)
            assert "\n" not in msg, msg
            if f"has no source={source}" in msg:
                continue
            assert "is missing; make it with `plas-collect env=" in msg, msg
        else:
            raise AssertionError(f"{dataset} source={source}: read {files}, but no file was made")
        names.append(ds.name)
        assert ds.name == dataset + {"local": "-local", "local-small": "-small-local"}[source]
    if source != "d4rl":
        assert sorted(names) == [
            n for n in OLD_LOCAL if n.endswith("-small-local") == (source == "local-small")
        ]


@pytest.mark.parametrize("env", ENVS)
@pytest.mark.parametrize("size", ["full", "small"])
def test_a_local_source_reads_the_files_plas_collect_writes(hydra_ready, tmp_path, env, size):
    source = "local" if size == "full" else "local-small"
    for level in LEVELS:
        if level == "medium-replay" and size == "small":
            continue
        parts = ["medium", "expert"] if level == "medium-expert-b" else [level]
        want = [collect_out(tmp_path, env, lv, size) for lv in parts]
        for path in want:
            write_d4rl_file(path, n=60, obs_dim=DIMS[env][0], act_dim=DIMS[env][1])
        ds = dataset_cfg(tmp_path, f"dataset={env}-{level}", f"source={source}")
        assert [p for _, p in source_files(ds)] == want, (level, size)
    # the files read, with the paper's settings and the recorded name of the (b) dataset's local copy
    cfg = compose([f"dataset={env}-medium-expert-b", f"source={source}", f"data_dir={tmp_path / 'data'}"])
    data, files = load_transitions(cfg.dataset)
    assert files == [str(collect_out(tmp_path, env, lv, size)) for lv in ("medium", "expert")]
    assert cfg.dataset.name == f"{env}-medium-expert-b{'-small' if size == 'small' else ''}-local"
    d4rl = compose([f"dataset={env}-medium-expert-b"])
    assert (cfg.cvae.hidden, cfg.policy.max_latent_action) == (
        d4rl.cvae.hidden,
        d4rl.policy.max_latent_action,
    )


def test_a_missing_local_file_names_the_plas_collect_command(hydra_ready, tmp_path):
    ds = dataset_cfg(tmp_path, "dataset=hopper-medium-expert-b", "source=local-small")
    with pytest.raises(DatasetError) as err:
        source_files(ds)
    msg = str(err.value)
    assert "\n" not in msg and str(tmp_path / "data" / "hopper-medium-small.hdf5") in msg
    assert f"plas-collect env=hopper level=medium size=small data_dir={tmp_path / 'data'}`" in msg
    ds = dataset_cfg(
        tmp_path, "dataset=walker2d-medium-replay", "source=local", "dataset.path=/nowhere/x.hdf5"
    )
    with pytest.raises(DatasetError, match="file not found: /nowhere/x.hdf5"):
        source_files(ds)  # a file of one's own, named by dataset.path, is read as it is


@pytest.mark.parametrize("dataset, source, words", [
    ("hopper-medium-replay", "local-small", "medium-replay has one size"),
    ("antmaze-umaze", "local", "plas-collect makes the hopper, halfcheetah, walker2d datasets only"),
    ("door-human", "local-small", "plas-collect makes the"),
    ("quickstart", "local", "dataset 'hopper-quickstart-replay-40k' has no source=local"),
])
def test_pairs_plas_collect_does_not_make_are_refused_with_one_line(
    hydra_ready, tmp_path, dataset, source, words
):
    ds = dataset_cfg(tmp_path, f"dataset={dataset}", f"source={source}")
    with pytest.raises(DatasetError) as err:
        load_transitions(ds)
    assert "\n" not in str(err.value) and words in str(err.value), str(err.value)
    assert not (tmp_path / "data").exists()


def test_old_spellings_give_the_new_one(hydra_ready, tmp_path):
    for old in OLD_LOCAL:
        new = old_dataset_spelling(old)
        assert new and new.startswith("dataset=") and " source=local" in new, old
        assert dataset_cfg(tmp_path, *new.split()).name == old  # the same recorded name as before
    assert old_dataset_spelling("hopper-medium-replay-local") == "dataset=hopper-medium-replay source=local"
    assert old_dataset_spelling("hopper-medium-small-local") == "dataset=hopper-medium source=local-small"
    for name in ("hopper-medium", "hopper-nonsense-local", "minari-small", "quickstart"):
        assert old_dataset_spelling(name) is None, name
    with pytest.raises(MissingConfigException, match="hopper-medium-replay-local"):
        compose(["dataset=hopper-medium-replay-local"])  # no file of that name any more: Hydra's refusal


def test_plas_records_the_local_name(tmp_path, plas_env, command):
    """End to end (plas's main() in-process): a run on plas-collect's (small) file writes the former -local
    name in summary.json and under it in the run directory's path."""
    write_d4rl_file(collect_out(tmp_path, "hopper", "medium", "small"), n=300)
    run = tmp_path / "run"
    done = command(train_main, "experiment=debug", "dataset=hopper-medium", "source=local-small",
                   f"data_dir={tmp_path / 'data'}", "eval.episodes=1", f"hydra.run.dir={run}",
                   env={"PLAS_CVAE_CACHE": plas_env["PLAS_CVAE_CACHE"]})
    assert done.code == 0, done.err
    summary = json.loads((run / "summary.json").read_text())
    assert summary["dataset"] == "hopper-medium-small-local"
    assert summary["dataset_files"] == [str(tmp_path / "data" / "hopper-medium-small.hdf5")]
    assert Path(summary["dataset_files"][0]).is_file()


def test_the_plas_command_refuses_an_old_spelling_with_the_new_one(tmp_path, command):
    run_dir = tmp_path / "run"
    done = command(train_main, "dataset=hopper-medium-replay-local", f"hydra.run.dir={run_dir}")
    assert done.code == 2
    assert done.err.strip() == ("plas: error: dataset 'hopper-medium-replay-local' is now spelled "
                                   "`dataset=hopper-medium-replay source=local`")
    assert not run_dir.exists()
