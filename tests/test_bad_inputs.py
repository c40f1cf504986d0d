"""Bad inputs, each made for real: HDF5 files in D4RL's layout with one fault each, and bad settings. Every
one must end in one line naming the file and key (or the setting), before anything is written; through the
real `plas` command, exit code 2 and no run directory, cache or dataset left behind."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import fault_helpers
import h5py
import numpy as np
import pytest
from conftest import PLAS, write_d4rl_file

from plas.cli.batched import main as batched_main
from plas.cli.collect import main as collect_main
from plas.cli.sweep import main as sweep_main
from plas.cli.train import main as train_main
from plas.config import SETTINGS, SettingError, _unwrap, check_overrides, compose, validate
from plas.data.transitions import DatasetError
from plas.train.prepare import RunInputs
from plas.train.run_dir import LOCK
from plas.train.runner import run

N = 120  # rows of each corpus file


def _replace(key, value):
    def change(f):
        del f[key]
        f[key] = value
    return change


def _group(key):
    def change(f):
        del f[key]
        f.create_group(key).create_dataset("x", data=np.zeros(N))
    return change


def _at(row, value, otherwise=0.0, width=None):
    col = np.where(np.arange(N) == row, value, otherwise)
    return col if width is None else np.repeat(col[:, None], width, axis=1).astype(np.float32)


def _virtual(key, source_file):
    """`key` as a virtual dataset whose only source is array /r of `source_file` (which need not exist)."""
    def change(f):
        layout = h5py.VirtualLayout(shape=(N,), dtype="f4")
        layout[:] = h5py.VirtualSource(source_file, "r", shape=(N,))
        del f[key]
        f.create_virtual_dataset(key, layout, fillvalue=0)
    return change


# (name, how the file is damaged, key named in the line, words of the line)
DATA_FAULTS = [
    ("strings", _replace("observations", np.array([["a"] * 11] * N, dtype="S3")), "observations", "strings"),
    (
        "variable-length strings",
        lambda f: (
            f.__delitem__("rewards"),
            f.create_dataset("rewards", data=np.array(["x"] * N, dtype=object), dtype=h5py.string_dtype()),
        ),
        "rewards",
        "strings",
    ),
    ("group", _group("observations"), "observations", "is a group"),
    ("group of terminals", _group("terminals"), "terminals", "is a group"),
    (
        "complex actions",
        _replace("actions", (np.ones((N, 3)) + 1j).astype(np.complex64)),
        "actions",
        "complex",
    ),
    ("complex rewards", _replace("rewards", np.ones(N) + 1j), "rewards", "complex"),
    (
        "compound records",
        _replace("observations", np.zeros(N, dtype=[("a", "f4"), ("b", "f4")])),
        "observations",
        "compound",
    ),
    (
        "dangling soft link",
        lambda f: (f.__delitem__("actions"), f.__setitem__("actions", h5py.SoftLink("/no"))),
        "actions",
        "cannot be opened",
    ),
    (
        "external link",
        lambda f: (
            f.__delitem__("rewards"),
            f.__setitem__("rewards", h5py.ExternalLink("/nonexistent.h5", "/r")),
        ),
        "rewards",
        "cannot be opened",
    ),
    ("NaN observation", _replace("observations", _at(3, np.nan, 0.5, 11)), "observations", "NaN or inf"),
    ("inf action", _replace("actions", _at(3, np.inf, 0.5, 3)), "actions", "NaN or inf"),
    ("NaN reward", _replace("rewards", _at(3, np.nan)), "rewards", "NaN or inf"),
    (
        "inf next observation",
        _replace("next_observations", _at(3, -np.inf, 0.5, 11)),
        "next_observations",
        "NaN or inf",
    ),
    ("NaN terminal", _replace("terminals", _at(5, np.nan)), "terminals", "NaN or inf"),
    ("inf time-out", _replace("timeouts", _at(5, np.inf)), "timeouts", "NaN or inf"),
    ("terminal of 2", _replace("terminals", _at(5, 2.0)), "terminals", "0/1"),
    ("terminal of -1", _replace("terminals", _at(5, -1).astype(np.int64)), "terminals", "0/1"),
    ("time-out of 0.5", _replace("timeouts", _at(5, 0.5)), "timeouts", "0/1"),
    ("float64 beyond float32", _replace("rewards", _at(5, 1e300)), "rewards", "float32's range"),
    (
        "float16 inf",
        _replace("observations", _at(2, np.inf, 0.5, 11).astype(np.float16)),
        "observations",
        "NaN or inf",
    ),
    (
        "observation width 0",
        lambda f: (
            _replace("observations", np.zeros((N, 0), np.float32))(f),
            _replace("next_observations", np.zeros((N, 0), np.float32))(f),
        ),
        "observations",
        "width 0",
    ),
    ("action width 0", _replace("actions", np.zeros((N, 0), np.float32)), "actions", "width 0"),
    (
        "actions outside the box",
        _replace("actions", np.full((N, 3), 3.0, np.float32)),
        "actions",
        "outside the action box [-1, 1]",
    ),
    ("one action just outside", _replace("actions", _at(7, 1.001, 0.2, 3)), "actions", "1 of "),
    ("integer actions of 200", _replace("actions", np.full((N, 3), 200, np.uint8)), "actions", "action box"),
    ("rewards of 1e30", _replace("rewards", np.full(N, 1e30, np.float32)), "rewards", "cannot stay finite"),
    (
        "rewards near float32's max",
        _replace("rewards", np.full(N, 3e38, np.float32)),
        "rewards",
        "cannot stay finite",
    ),
    (
        "observations of 1e30",
        _replace("observations", np.full((N, 11), 1e30, np.float32)),
        "observations",
        "cannot stay finite",
    ),
    (
        "virtual dataset of a missing file",
        _virtual("rewards", "/nonexistent/source.h5"),
        "rewards",
        "virtual dataset whose source /nonexistent/source.h5:r is missing",
    ),
    (
        "virtual dataset of a missing array",
        _virtual("rewards", "."),
        "rewards",
        "virtual dataset whose source",
    ),
    (
        "dangling link in metadata",
        lambda f: f.__setitem__("metadata/env_id", h5py.ExternalLink("/nonexistent.h5", "/x")),
        "metadata/env_id",
        "cannot be read",
    ),
    ("3-D observations", _replace("observations", np.ones((N, 11, 1), np.float32)), "observations", "2-D"),
    ("scalar rewards", _replace("rewards", np.float32(1.0)), "rewards", "shape"),
]


def corpus_file(tmp_path: Path, name: str, change) -> Path:
    path = write_d4rl_file(tmp_path / f"{re.sub(r'[^a-z0-9]+', '_', name)}.hdf5", n=N, episode_len=40)
    with h5py.File(path, "r+") as f:
        change(f)
    return path


def data_config(path: Path, *extra: str):
    return compose(
        [
            "experiment=debug",
            "dataset=hopper-medium",
            f"dataset.path={path}",
            "dataset.env_id=null",
            "dataset.obs_dim=null",
            "dataset.action_dim=null",
            *extra,
        ]
    )


@pytest.mark.parametrize("name,change,key,words", DATA_FAULTS, ids=[f[0] for f in DATA_FAULTS])
def test_each_data_fault_is_one_line_naming_the_file_and_key(tmp_path, name, change, key, words):
    path = corpus_file(tmp_path, name, change)
    with pytest.raises(DatasetError) as e:
        RunInputs(data_config(path))
    line = str(e.value)
    assert "\n" not in line and str(path) in line and f"key '{key}'" in line and words in line, line


def test_a_good_file_of_integers_and_booleans_is_read(tmp_path):
    """Integer observations and boolean / 0-1 integer flags are numbers: read and cast to float32."""
    path = corpus_file(tmp_path, "ints", lambda f: (_replace("observations", np.ones((N, 11), np.int64))(f),
                                                   _replace("terminals", _at(5, 1).astype(np.int8))(f)))
    data = RunInputs(data_config(path)).data
    assert data.observations.dtype == np.float32 and data.terminals.max() == 1.0


def test_metadata_that_is_not_utf8_is_read_and_compared_not_a_crash(tmp_path):
    path = corpus_file(
        tmp_path, "utf8", lambda f: f.__setitem__("metadata/env_id", np.bytes_(b"Hop\xffper-v5"))
    )
    with pytest.raises(
        DatasetError, match=r"was collected in Hop\\xffper-v5, but dataset.env_id is Hopper-v5"
    ):
        RunInputs(data_config(path, "dataset.env_id=Hopper-v5"))


def test_a_data_path_that_is_not_a_file_says_what_it_is(tmp_path):
    (tmp_path / "adir").mkdir()
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "zero").symlink_to("/dev/zero")
    (tmp_path / "loop").symlink_to("loop")
    for name, words in (("adir", "is a directory"), ("fifo", "is not a regular file"),
                        ("zero", "is not a regular file"), ("loop", "file not found")):
        with pytest.raises(DatasetError) as e:
            RunInputs(data_config(tmp_path / name))
        assert str(tmp_path / name) in str(e.value) and words in str(e.value), str(e.value)


def test_a_virtual_dataset_whose_sources_are_there_is_read(tmp_path):
    source = tmp_path / "source.h5"
    with h5py.File(source, "w") as f:
        f["r"] = np.full(N, 0.5, np.float32)
    path = corpus_file(tmp_path, "vds", _virtual("rewards", str(source)))
    assert (RunInputs(data_config(path)).data.rewards == 0.5).all()


def test_clip_actions_clips_only_when_asked_and_says_how_many(tmp_path, capsys):
    path = corpus_file(
        tmp_path, "out", _replace("actions", _at(7, 1.5, 0.2, 3) * np.array([1, -1, 1], np.float32))
    )
    with pytest.raises(DatasetError, match="1 of 117 transitions outside the action box"):
        RunInputs(data_config(path))
    data = RunInputs(data_config(path, "dataset.clip_actions=true")).data
    assert np.abs(data.actions).max() == 1.0 and (data.actions[7] == [1.0, -1.0, 1.0]).all()
    assert "clipped the actions of 1 of 117 transitions into [-1, 1] (dataset.clip_actions=true)" in \
        capsys.readouterr().out


def test_reward_scale_depends_on_the_discount(tmp_path):
    """The returns' scale is |r| / (1 - discount), or |r| times the data's length without discounting; above
    1e12 the data is refused."""
    path = corpus_file(tmp_path, "r", _replace("rewards", np.full(N, 2e10, np.float32)))
    with pytest.raises(DatasetError, match=r"policy.discount 0.99 the returns reach 2e\+12, beyond 1e\+12"):
        RunInputs(data_config(path))
    RunInputs(data_config(corpus_file(tmp_path, "ok", _replace("rewards", np.full(N, -1e10, np.float32)))))
    big = corpus_file(tmp_path, "big", _replace("rewards", np.full(N, 1e11, np.float32)))
    RunInputs(data_config(big, "policy.discount=0"))
    with pytest.raises(DatasetError, match=r"policy.discount 1 the returns reach 1.17e\+13"):
        RunInputs(data_config(big, "policy.discount=1"))  # 117 transitions of 1e11


# ---- settings --------------------------------------------------------------------------------------------
FLOATS = [k for k, s in SETTINGS.items() if _unwrap(s.type)[0] is float and "[]" not in k]

SETTING_FAULTS = [
    ("seed=1.5", "setting 'seed' must be an integer, got 1.5"),
    ("seed=1e3", "setting 'seed' must be an integer, got 1000.0"),
    ("seed=abc", "setting 'seed' must be an integer, got 'abc'"),
    ("seed='3'", "setting 'seed' must be an integer, got '3'"),
    ("seed=null", "setting 'seed' must be an integer, got None"),
    ("seed=true", "setting 'seed' must be an integer, got True"),
    ("seed=-1", "setting 'seed' must be in [0, 4294967294]"),
    ("seed=4294967295", "setting 'seed' must be in [0, 4294967294]"),  # seed + 1 would leave numpy's range
    ("seed=99999999999999999999", "setting 'seed' must be in [0, 4294967294]"),
    ("dataset.generate={level: random, seed: 4294967295}", "setting 'dataset.generate.seed' must be in"),
    ("policy.steps=true", "setting 'policy.steps' must be an integer, got True"),
    ("cvae.batch_size=false", "setting 'cvae.batch_size' must be an integer, got False"),
    ("eval.episodes=true", "setting 'eval.episodes' must be an integer, got True"),
    ("cvae.latent_dim=true", "setting 'cvae.latent_dim' must be null or an integer, got True"),
    ("flush_denormals=1", "setting 'flush_denormals' must be true or false, got 1"),
    ("dataset.clip_actions='yes'", "setting 'dataset.clip_actions' must be true or false, got 'yes'"),
    ("dataset.max_episode_steps=0", "setting 'dataset.max_episode_steps' must be null or >= 1"),
    ("dataset.name=../../escape", "setting 'dataset.name' must be one folder name (1-200 characters, no '/'"),
    ("dataset.name=..", "setting 'dataset.name' must be one folder name"),
    ("dataset.name=" + "x" * 5000, "got 'xxxxxxxxxx"),  # a long value is shortened: "... (5002 characters)"
    ("foo=1", "unknown setting 'foo'"),
    ("+foo=1", "unknown setting 'foo'"),
    ("++policy.foo=1", "unknown setting 'policy.foo'"),
    ("policy.max_latnt_action=1", "did you mean 'policy.max_latent_action'?"),
    ("~seed", "setting 'seed' cannot be removed"),
    ("network=nope", "unknown network 'nope'"),
    ("policy.steps=[1,2", "cannot parse override 'policy.steps=[1,2'"),
    ("=5", "no key before '='"),
    ("seed==3", "cannot parse override 'seed==3'"),
] + [(f"{key}={value}", f"setting '{key}' must be a finite number, got {value}")
     for key in FLOATS for value in ("inf", "-inf", "nan")]


@pytest.mark.parametrize("override,line", SETTING_FAULTS)
def test_each_bad_setting_is_one_line_naming_it(override, line):
    with pytest.raises(SettingError) as e:
        check_overrides([override])
    assert "\n" not in str(e.value) and line in str(e.value) and len(str(e.value)) < 400, str(e.value)


def test_every_float_setting_is_in_the_inf_corpus():
    assert {"cvae.lr", "cvae.kl_weight", "policy.actor_lr", "policy.critic_lr", "policy.tau", "policy.lmbda",
            "policy.discount", "policy.max_latent_action", "perturbation.epsilon", "dataset.max_action",
            "dataset.ref_min_score", "dataset.ref_max_score"} <= set(FLOATS)


@pytest.mark.parametrize(
    "override,line",
    [
        (
            "dataset.path=${nope}",
            "setting 'dataset.path' is '${nope}', which cannot be resolved: Interpolation key "
            "'nope' not found",
        ),
        (
            "cvae_cache_dir=${oc.env:PLAS_TEST_UNSET_VARIABLE}",
            "setting 'cvae_cache_dir' is '${oc.env:PLAS_TEST_UNSET_VARIABLE}', which cannot be",
        ),
        ("seed=${nope}", "setting 'seed' is '${nope}', which cannot be resolved"),
        ("policy.tau=${policy.nope}", "setting 'policy.tau' is '${policy.nope}', which cannot be resolved"),
        ("policy.actor_lr=${cvae.kl_weight}", None),  # a good interpolation resolves
        ("cvae_cache_dir=???", "setting 'cvae_cache_dir' is missing (set it with cvae_cache_dir=...)"),
    ],
)
def test_interpolation_errors_and_missing_values_are_refused_before_the_run(override, line, monkeypatch):
    monkeypatch.delenv("PLAS_TEST_UNSET_VARIABLE", raising=False)
    check_overrides([override])  # resolved only in the whole config
    cfg = compose(["experiment=debug", override])
    if line is None:
        validate(cfg)
        return
    with pytest.raises(SettingError) as e:
        validate(cfg)
    assert "\n" not in str(e.value) and str(e.value).startswith(line), str(e.value)


def test_a_file_where_a_directory_is_meant_is_refused(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for key in ("cvae_cache_dir", "data_dir"):
        for value, words in ((afile, f"must name a directory, got {afile}"),
                             (afile / "sub", f"({afile}, on its path, is not)")):
            with pytest.raises(SettingError) as e:
                validate(compose(["experiment=debug", f"{key}={value}"]))
            assert str(e.value).startswith(f"setting '{key}' ") and words in str(e.value), str(e.value)


@pytest.fixture
def read_only_dir(tmp_path):
    with fault_helpers.read_only_dir(tmp_path / "ro") as path:
        yield path


def test_an_unwritable_cvae_cache_is_refused_unless_it_holds_the_cvae(tmp_path, read_only_dir):
    data = write_d4rl_file(tmp_path / "d.hdf5", n=N)
    cache = read_only_dir / "cache"
    cfg = data_config(data, f"cvae_cache_dir={cache}")
    with pytest.raises(SettingError) as e:
        run(cfg, tmp_path / "run")
    assert str(e.value).startswith(f"setting 'cvae_cache_dir' ({cache}): {read_only_dir} is not writable")
    run_dir = tmp_path / "run"  # run() holds the directory (its lock) while it checks: nothing else is there
    assert not run_dir.exists() or {p.name for p in run_dir.iterdir()} <= {LOCK}


# ---- through the real command ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "case",
    [
        "NaN terminal",
        "actions outside the box",
        "interpolation",
        "run dir is a file",
        "argparse",
        "no such config",
    ],
)
def test_the_plas_command_refuses_in_one_line_with_exit_2_and_leaves_nothing(
    tmp_path, plas_env, command, case
):
    """plas's main() in-process, as the console script calls it (test_the_console_script_refuses_... runs the
    real process once)."""
    faults = {f[0]: f for f in DATA_FAULTS}
    afile = tmp_path / "afile"
    afile.write_text("x")
    data = write_d4rl_file(tmp_path / "good.hdf5", n=N)
    run_dir = tmp_path / "run"
    args, words = {
        "interpolation": (
            ["cvae_cache_dir=${nope}"],
            "setting 'cvae_cache_dir' is '${nope}', which cannot be",
        ),
        "run dir is a file": (
            [f"hydra.run.dir={afile}/sub"],
            "cannot write the run directory (hydra.run.dir)",
        ),
        "argparse": (["--no-such-option"], "unrecognized arguments: --no-such-option"),
        "no such config": (["--config-name=nope"], "Cannot find primary config 'nope'"),  # Hydra's own
    }.get(case, ([], None))
    if words is None:
        name, change, key, words = faults[case]
        data = corpus_file(tmp_path, name, change)
    before = set(tmp_path.iterdir())
    done = command(train_main, *args, "experiment=debug", "dataset=hopper-medium", f"dataset.path={data}",
                   "dataset.env_id=null", "dataset.obs_dim=null", "dataset.action_dim=null",
                   *([] if case == "run dir is a file" else [f"hydra.run.dir={run_dir}"]), cwd=tmp_path,
                   env={k: plas_env[k] for k in ("PLAS_CVAE_CACHE", "PLAS_DATA_DIR")})
    assert done.code == 2, done.err[-3000:]
    assert len(done.err_lines) == 1 and done.err_lines[0].startswith("plas: error: "), done.err
    assert words in done.err_lines[0], done.err
    assert set(tmp_path.iterdir()) == before  # no run directory, no CVAE cache, no dataset
    assert not Path(plas_env["PLAS_CVAE_CACHE"]).exists()


def test_the_console_script_refuses_in_one_line_with_exit_2_and_leaves_nothing(tmp_path, plas_env):
    """The real process, once: the exit code and the one line of the installed command."""
    data = corpus_file(tmp_path, "nan", dict((f[0], f[1]) for f in DATA_FAULTS)["NaN terminal"])
    before = set(tmp_path.iterdir())
    proc = subprocess.run([*PLAS, "experiment=debug", "dataset=hopper-medium", f"dataset.path={data}",
                           "dataset.env_id=null", "dataset.obs_dim=null", "dataset.action_dim=null",
                           f"hydra.run.dir={tmp_path / 'run'}"],
                          env=plas_env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert len(err) == 1 and err[0].startswith("plas: error: ") and "key 'terminals'" in err[0], proc.stderr
    assert set(tmp_path.iterdir()) == before
    assert not Path(plas_env["PLAS_CVAE_CACHE"]).exists()


@pytest.mark.parametrize("which, before", [("plas", []), ("plas-collect", ["outputs"])])
def test_a_refused_command_removes_the_default_output_folders_it_made_and_keeps_the_ones_there_before(
        tmp_path, plas_env, command, which, before):
    """Hydra makes the default run (or log) directory and every missing folder above it before the job starts
    (outputs/runs/<dataset>/<time>, outputs/collect/logs/...); a command refused there removes what it made
    (one helper, plas.cli.composing.remove_made_folders, for both commands)."""
    main, args = {"plas": (train_main, ["experiment=debug", "dataset.path=/nonexistent.hdf5"]),
                  "plas-collect": (collect_main, ["env=nope"])}[which]
    for name in before:
        (tmp_path / name).mkdir()
    done = command(main, *args, prog=which, cwd=tmp_path,
                   env={"PLAS_COLLECT_DIR": None, "PLAS_CVAE_CACHE": plas_env["PLAS_CVAE_CACHE"],
                        "PLAS_DATA_DIR": plas_env["PLAS_DATA_DIR"]})
    assert done.code == 2 and len(done.err_lines) == 1, done.err
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == before


# ---- the other commands' options -------------------------------------------------------------------------
def _refusal(capsys, main, argv) -> str:
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1, (argv, err)
    return err[0]


def test_plas_sweep_refuses_bad_sweeps_overrides_and_options_in_one_line(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for argv, words in [
        (["list", "nope"], "Could not find 'sweep/nope'"),
        (["list", "figure6", "seed=abc"], "setting 'seed' must be an integer, got 'abc'"),
        (["list", "figure6", "foo=1"], "unknown setting 'foo'"),
        (["cost", "figure6", "--steps", "-1"], "--steps must be at least 1, got -1"),
        (["cost", "figure6", "--repeats", "0"], "--repeats must be at least 1, got 0"),
        (
            ["batched", "figure6", "--out", afile],
            f"--out {afile}: cannot be written ({afile} is not a directory)",
        ),
    ]:
        line = _refusal(capsys, sweep_main, argv)
        assert line.startswith("plas-sweep: error: ") and words in line, (argv, line)


def test_plas_batched_refuses_an_out_that_cannot_be_written_before_training(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    data = write_d4rl_file(tmp_path / "d.hdf5", n=N)
    for out in (afile, afile / "sub"):
        line = _refusal(capsys, batched_main, ["--members", "seed=0,1", "--out", out, "experiment=debug",
                                       "dataset=hopper-medium", f"dataset.path={data}", "dataset.env_id=null",
                                       f"cvae_cache_dir={tmp_path / 'cache'}"])
        assert line == f"plas-batched: error: --out {out}: cannot be written ({afile} is not a directory)", (
            line
        )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "d.hdf5"]
