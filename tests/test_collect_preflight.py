"""plas-collect checks its output path, work folder, settings and disk space before it trains or writes
anything: each fault made for real (a directory or a foreign file at `out`, a read-only folder, a tiny file
system) ends in one line, and no file or folder is left behind."""

from __future__ import annotations

from collections import namedtuple

import fault_helpers
import numpy as np
import pytest
from omegaconf import OmegaConf

from plas.data.collect import preflight
from plas.data.collect.recipe import CollectError, check_settings, collect, load_config
from plas.data.d4rl_write import write_d4rl_hdf5


def tiny(tmp, **extra):
    """A random-level collection of 200 transitions (no SAC) into tmp/x.hdf5, its work folder tmp/work."""
    settings = {
        "env": "hopper",
        "level": "random",
        "size": "small",
        "progress": False,
        "out": str(tmp / "x.hdf5"),
        "work_dir": str(tmp / "work"),
        "max_episode_steps": 40,
        "sizes": {"small": {"random": 200, "medium": 200, "expert": 200}},
    }
    return load_config(OmegaConf.merge(settings, extra))


def refused(cfg) -> str:
    with pytest.raises(CollectError) as e:
        collect(cfg)
    assert "\n" not in str(e.value)
    return str(e.value)


def complete_file(path, env_id="Hopper-v5", level="random", size="small"):
    arrays = {
        "observations": np.zeros((4, 11), np.float32),
        "actions": np.zeros((4, 3), np.float32),
        "rewards": np.zeros(4, np.float32),
        "terminals": np.zeros(4, bool),
        "timeouts": np.zeros(4, bool),
    }
    return write_d4rl_hdf5(path, arrays, {"env_id": env_id, "level": level, "size": size})


@pytest.fixture
def read_only_dir(tmp_path):
    with fault_helpers.read_only_dir(tmp_path / "ro") as path:
        yield path


def test_out_that_is_a_directory(tmp_path):
    (tmp_path / "x.hdf5").mkdir()
    assert (
        refused(tiny(tmp_path)) == f"setting 'out' ({tmp_path / 'x.hdf5'}) is a directory; name the .hdf5 "
        "file to write"
    )
    assert not (tmp_path / "work").exists()


def test_out_below_a_file_or_in_a_read_only_folder(tmp_path, read_only_dir):
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "afile" / "x.hdf5"
    assert refused(tiny(tmp_path, out=str(out))) == f"setting 'out' ({out}) cannot be written: " \
                                                    f"{tmp_path / 'afile'} is not a directory"
    out = read_only_dir / "sub" / "x.hdf5"
    assert refused(tiny(tmp_path, out=str(out))) == f"setting 'out' ({out}) cannot be written: " \
                                                    f"{read_only_dir} is not writable"
    assert not (tmp_path / "work").exists()


def test_an_existing_file_is_never_overwritten(tmp_path):
    out = tmp_path / "x.hdf5"
    out.write_text("my notes")
    assert "exists and is not a complete plas-collect dataset" in refused(tiny(tmp_path))
    assert out.read_text() == "my notes"
    out.unlink()
    complete_file(out, env_id="Walker2d-v5", level="medium")
    line = refused(tiny(tmp_path))
    assert (
        "already holds another collection (env_id Walker2d-v5, level medium; this one has env_id Hopper-v5, "
        "level random)" in line
    ), line
    complete_file(out)  # the same collection, complete: nothing to do
    assert collect(tiny(tmp_path)) == out and not (tmp_path / "work").exists()


def test_work_dir_that_is_a_file(tmp_path):
    (tmp_path / "work").write_text("x")
    assert refused(tiny(tmp_path)) == f"setting 'work_dir' ({tmp_path / 'work'}) cannot be written: " \
                                      f"{tmp_path / 'work'} is not a directory"


def test_not_enough_disk_space_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(preflight.shutil, "disk_usage", lambda p: usage(10**9, 10**9 - 20_000, 20_000))
    line = refused(tiny(tmp_path, sizes={"small": {"random": 1000}}))
    # 1000 rows of 202 bytes (11 + 11 + 3 + 1 float32, 2 bools, 12 float64) beside out and as rollout chunks
    assert line.startswith("not enough disk space: the collection needs about 0.4 MB on ") and \
        "(1000 transitions of data, the rollout) and 0.0 MB is free" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_small_file_system_is_refused_for_real(tmp_path):
    """A 1 MB tmpfs cannot take 20,000 transitions (4 MB, and as many again in rollout chunks): refused at
    once, with nothing written to it."""
    if not fault_helpers.can_mount():
        pytest.skip("mounting a small tmpfs needs root and PLAS_TEST_MOUNTS=1")
    with fault_helpers.tmpfs(tmp_path / "small", "1m") as mnt:
        line = refused(tiny(tmp_path, out=str(mnt / "x.hdf5"), work_dir=str(mnt / "work"),
                            sizes={"small": {"random": 20_000}}))
        assert line.startswith(f"not enough disk space: the collection needs about 8.1 MB on {mnt} "), line
        assert list(mnt.iterdir()) == []


@pytest.mark.parametrize(
    "override,line",
    [
        ({"seed": 2**32 - 1}, "setting 'seed' must be at most 4293967295"),
        ({"seed": -1}, "setting 'seed' must be a non-negative integer, got -1"),
        ({"seed": 1.5}, "setting 'seed' must be a non-negative integer, got 1.5"),
        (
            {"agent": {"learning_rate": float("inf")}},
            "setting 'agent.learning_rate' must be a finite number > 0",
        ),
        (
            {"agent": {"gamma": float("nan")}},
            "setting 'agent.gamma' must be a finite number in [0, 1], got nan",
        ),
        ({"agent": {"tau": 2}}, "setting 'agent.tau' must be a finite number in (0, 1], got 2"),
        (
            {"agent": {"net_arch": []}},
            "setting 'agent.net_arch' must be a non-empty list of positive integers",
        ),
        ({"agent": {"net_arch": [64, True]}}, "setting 'agent.net_arch' must be a non-empty list"),
        ({"agent": {"device": "tpu"}}, "setting 'agent.device' must be auto, cpu or cuda, got 'tpu'"),
        ({"agent": {"torch_threads": 0}}, "setting 'agent.torch_threads' must be a positive integer, got 0"),
        ({"agent": {"batch_size": True}}, "setting 'agent.batch_size' must be a positive integer, got True"),
        (
            {"medium": {"fraction": float("inf")}},
            "setting 'medium.fraction' must be a finite number in (0, 1]",
        ),
        (
            {"expert": {"target_return": float("-inf")}},
            "setting 'expert.target_return' must be null or a finite number, got -inf",
        ),
        ({"progress": 1}, "setting 'progress' must be true or false, got 1"),
        ({"agent": {"lr": 1e-3}}, "unknown setting 'agent.lr' (conf/collect.yaml lists every setting)"),
        (
            {"agent": {"learning_rat": 1e-3}},
            "unknown setting 'agent.learning_rat' (did you mean 'agent.learning_rate'?)",
        ),
        ({"sede": 1}, "unknown setting 'sede' (did you mean 'seed'?)"),
        (
            {"envs": {"hopper": {"env_id": "NoSuchEnv-v0"}}},
            "setting 'envs.hopper.env_id': cannot make env 'NoSuchEnv",
        ),
    ],
)
def test_bad_settings_are_one_line(tmp_path, override, line):
    assert refused(tiny(tmp_path, **override)).startswith(line)
    assert not (tmp_path / "work").exists() and not (tmp_path / "x.hdf5").exists()


def test_new_envs_and_sizes_may_be_added(tmp_path):
    check_settings(tiny(tmp_path, envs={"hopper4": {"env_id": "Hopper-v4"}}, sizes={"tiny": {"random": 5}}))


@pytest.mark.parametrize("args,words", [
    (["foo=1"], "unknown setting 'foo' (conf/collect.yaml lists every setting)"),  # Hydra's refusal
    (["level=random", "out=OUTDIR"], "is a directory; name the .hdf5 file to write"),
    (["seed=[1"], "plas-collect: error: "),
])
def test_the_console_script_refuses_in_one_line_and_leaves_nothing(tmp_path, command, args, words):
    """plas-collect's main() in-process (tests/test_collect.py starts the real process once)."""
    from plas.cli.collect import main

    (tmp_path / "outdir").mkdir()
    before = sorted(tmp_path.rglob("*"))
    args = [a.replace("OUTDIR", str(tmp_path / "outdir")) for a in args]
    done = command(main, *args, f"work_dir={tmp_path / 'work'}", f"data_dir={tmp_path / 'data'}",
                   prog="plas-collect", cwd=tmp_path)
    err = done.err_lines
    assert done.code == 2 and len(err) == 1, done.err[-3000:]
    assert err[0].startswith("plas-collect: error: ") and words in err[0], err
    assert sorted(tmp_path.rglob("*")) == before  # no work_dir/logs/..., no data_dir


def test_rows_are_counted_in_d4rl_columns():
    import gymnasium as gym

    env = gym.make("Hopper-v5")
    assert preflight.row_bytes(env) == 4 * (11 + 11 + 3 + 1) + 2 + 8 * (6 + 6)
    env.close()
