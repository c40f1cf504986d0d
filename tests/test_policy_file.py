"""Using what was trained: a tiny real run's policy.pt loaded with plas.load_policy, evaluated by plas-eval
with the run's own returns, recorded to MP4s that decode to every frame, exported to modules that run without
plas; the refusals (another env's spaces, a file with pickled objects); the run's console.log."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import PLAS, write_d4rl_file

import plas
from plas.algo.networks import CVAE, LatentActor, LatentPolicy, Perturbation
from plas.cli.eval import main
from plas.policy import PolicyFileError, save_policy
from plas.train.console import ConsoleFile, console_log

EVAL = [sys.executable, "-m", "plas.cli.eval"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """One tiny real `plas` run (Hopper-v5, 3 evaluation episodes), shared by this file's tests."""
    root = tmp_path_factory.mktemp("policy_run")
    env = {**os.environ, "PLAS_CVAE_CACHE": str(root / "cache"), "PLAS_DATA_DIR": str(root / "datasets"),
           "PYTHONUNBUFFERED": "1"}
    data = write_d4rl_file(root / "hopper_tiny.hdf5", n=400, episode_len=100)
    out = root / "run"
    proc = subprocess.run(PLAS + ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}",
                                  "eval.episodes=3", f"hydra.run.dir={out}"],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def plas_eval(*args):
    """The real command, in its own process."""
    return subprocess.run(EVAL + [str(a) for a in args], capture_output=True, text=True, timeout=300)


def eval_main(capsys, *args) -> tuple[int, str, str]:
    """plas-eval's main in this process (no start-up cost): (exit code, stdout, stderr)."""
    capsys.readouterr()
    try:
        main([str(a) for a in args])
        code = 0
    except SystemExit as e:
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


def final_eval_row(run_dir: Path) -> dict:
    return list(csv.DictReader(open(run_dir / "eval.csv")))[-1]


def test_policy_file_is_plain_data_with_the_runs_identity(run_dir):
    record = torch.load(run_dir / "policy.pt", weights_only=True)  # tensors, numbers, strings, lists, dicts
    summary = json.loads((run_dir / "summary.json").read_text())
    assert record["format"] == "plas-policy" and record["env_id"] == "Hopper-v5"
    assert (record["obs_dim"], record["action_dim"], record["latent_dim"]) == (11, 3, 6)
    assert (record["max_action"], record["max_latent_action"], record["epsilon"]) == (1.0, 2.0, 0.0)
    assert record["actor_hidden"] == record["decoder_hidden"] == [32, 32] and record["perturbation"] is None
    assert record["obs_layout"] == [{"key": "obs", "shape": [11]}]
    assert set(record["decoder"]) == {f"{i}.{w}" for i in (0, 2, 4) for w in ("weight", "bias")}  # no encoder
    for key in ("settings_digest", "data_fingerprint", "cvae_key"):
        assert record[key] == summary[key], key
    assert record["provenance"] == {**summary["provenance"], "ended_at": None}
    assert record["dataset"] == "hopper-medium" and record["seed"] == 0 and record["eval_episodes"] == 3


def test_load_policy_acts_on_one_observation_or_a_batch_without_touching_the_rng(run_dir):
    rng = torch.get_rng_state()
    policy = plas.load_policy(run_dir)  # a run directory or its policy.pt
    assert torch.equal(rng, torch.get_rng_state())  # built on the meta device: no initialisation drawn
    same = plas.load_policy(run_dir / "policy.pt")
    obs = np.random.default_rng(1).normal(size=(5, 11))
    batch = policy.act(obs)
    assert batch.shape == (5, 3) and batch.dtype == np.float32 and np.abs(batch).max() <= 1.0
    assert policy.act(obs[2]).shape == (3,)
    np.testing.assert_allclose(policy.act(obs[2]), batch[2], rtol=0, atol=1e-6)  # another kernel for one row
    assert np.array_equal(same.act(obs), batch)
    assert (
        policy.info["settings_digest"]
        == json.loads((run_dir / "summary.json").read_text())["settings_digest"]
    )
    with pytest.raises(ValueError, match="observations of size 10, the policy takes 11"):
        policy.act(np.zeros(10))


def test_plas_eval_gives_the_runs_final_evaluation(run_dir, tmp_path, capsys):
    out = plas_eval(run_dir, "--json", tmp_path / "eval.json")
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "eval.json").read_text())
    row = final_eval_row(run_dir)
    # the same Evaluator, episodes and reset seeds as the run's last evaluation: the same numbers, not close
    # ones
    assert (report["episodes"], report["seed"]) == (3, 0) and len(report["returns"]) == 3
    assert report["return_mean"] == float(row["return_mean"]) and report["return_std"] == float(
        row["return_std"]
    )
    assert report["normalized_score_mean"] == pytest.approx(float(row["normalized_score"]), rel=1e-12)
    assert "(the same)" in out.stdout and "normalised score" in out.stdout
    # another seed: other episodes
    code, _, err = eval_main(capsys, run_dir / "policy.pt", "--seed", 5, "--episodes", 2, "--json",
                             tmp_path / "other.json")
    assert code == 0, err
    assert json.loads((tmp_path / "other.json").read_text())["episodes"] == 2


@pytest.mark.slow  # encodes and decodes MP4s; plas-eval itself stays in the default run
def test_video_files_decode_to_every_frame_of_their_episodes(run_dir, tmp_path):
    pytest.importorskip("moviepy")
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    out = plas_eval(run_dir, "--video", tmp_path / "videos", "--video-episodes", "0,2", "--json",
                    tmp_path / "eval.json")
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "eval.json").read_text())
    assert report["return_mean"] == float(final_eval_row(run_dir)["return_mean"])  # rendering changes nothing
    assert sorted(p.name for p in (tmp_path / "videos").iterdir()) == ["episode-0.mp4", "episode-2.mp4"]
    for i in (0, 2):
        frames = imageio_ffmpeg.read_frames(str(tmp_path / "videos" / f"episode-{i}.mp4"))
        meta = next(frames)
        count = 0
        for frame in frames:
            assert len(frame) == meta["size"][0] * meta["size"][1] * 3
            count += 1
        assert count == report["episode_lengths"][i] + 1  # the reset's frame and one per step


BLOCK_PLAS = """
import sys
class NoPlas:
    def find_spec(self, name, path=None, target=None):
        if name == "plas" or name.startswith("plas."):
            raise ImportError("plas imported by the exported module")
sys.meta_path.insert(0, NoPlas())
import numpy as np
obs = np.load("obs.npy")
"""


def test_exported_modules_run_without_plas(run_dir, tmp_path, capsys):
    exports = [tmp_path / "policy.ts", tmp_path / "policy.onnx"]
    have_onnx = all(_importable(m) for m in ("onnx", "onnxscript", "onnxruntime"))
    code, out, err = eval_main(
        capsys, run_dir, *[a for f in exports[: 1 + have_onnx] for a in ("--export", f)]
    )
    assert code == 0, err
    assert "TorchScript" in out and "differs from act() by at most 0)" in out
    policy = plas.load_policy(run_dir)
    obs = np.random.default_rng(3).normal(size=(9, 11)).astype(np.float32)
    np.save(tmp_path / "obs.npy", obs)
    script = BLOCK_PLAS + """
import torch
np.save("ts.npy", torch.jit.load("policy.ts")(torch.as_tensor(obs)).detach().numpy())
if len(sys.argv) > 1:
    import onnxruntime
    session = onnxruntime.InferenceSession("policy.onnx", providers=["CPUExecutionProvider"])
    np.save("onnx.npy", session.run(None, {"obs": obs})[0])
assert not [m for m in sys.modules if m.split(".")[0] == "plas"]
"""
    # cwd a temporary folder and PYTHONPATH only the third-party packages' folders: plas is not on the path,
    # and the finder refuses it even where an editable install would find it
    roots = {str(Path(__import__(m).__file__).parents[1]) for m in ("numpy", "torch")
             + (("onnxruntime",) if have_onnx else ())}
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PYTHONPATH": os.pathsep.join(roots)}
    child = subprocess.run(
        [sys.executable, "-c", script] + (["onnx"] if have_onnx else []),
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert child.returncode == 0, child.stderr[-3000:]
    expected = policy.act(obs)
    np.testing.assert_allclose(np.load(tmp_path / "ts.npy"), expected, rtol=0, atol=1e-6)
    if have_onnx:
        assert "ONNX" in out
        np.testing.assert_allclose(np.load(tmp_path / "onnx.npy"), expected, rtol=0, atol=1e-6)


def _importable(module: str) -> bool:
    try:
        __import__(module)
    except ImportError:
        return False
    return True


def test_an_env_with_other_spaces_is_refused_in_one_line(run_dir, capsys):
    code, out, err = eval_main(capsys, run_dir, "--env-id", "Walker2d-v5")
    assert code == 2 and out == ""
    assert err.strip().splitlines() == [
        "plas-eval: error: env 'Walker2d-v5' has obs/action sizes 17/6 with actions in [-1, 1], "
        f"but the policy ({run_dir / 'policy.pt'}) takes 11/3 with actions in [-1, 1]"
    ]
    code, _, err = eval_main(capsys, run_dir, "--env-id", "NoSuchEnv-v0")
    # (an unknown id makes plas look among gymnasium-robotics' envs, whose import may print a notice first)
    errors = [line for line in err.splitlines() if "error" in line]
    assert code == 2 and len(errors) == 1 and err.strip().endswith(errors[0])
    assert errors[0].startswith("plas-eval: error: cannot make env 'NoSuchEnv-v0'")
    code, _, err = eval_main(capsys, run_dir, "--export", "x.ts", "--episodes", 3)
    assert code == 2 and err.startswith("plas-eval: error: --export writes files and evaluates nothing")


def test_output_paths_that_cannot_be_written_are_refused_in_one_line_before_evaluating(
    run_dir, tmp_path, capsys
):
    afile = tmp_path / "afile"
    afile.write_text("x")
    (tmp_path / "adir").mkdir()
    for args, words in [
        (["--video", afile], f"--video {afile}: not a directory"),
        (
            ["--video", afile / "sub"],
            f"--video {afile / 'sub'}: cannot be written ({afile} is not a directory)",
        ),
        (["--json", tmp_path / "adir"], f"--json {tmp_path / 'adir'}: is a directory"),
        (["--json", afile / "r.json"], f"cannot be written ({afile} is not a directory)"),
        (["--export", tmp_path / "adir"], "is a directory"),
        (["--export", afile / "p.ts"], f"cannot be written ({afile} is not a directory)"),
        (["--export", "/proc/plas-nonexistent/p.ts"], "/proc/plas-nonexistent"),  # only the write can tell
        (["--device", "garbage"], "--device garbage: "),
    ]:
        code, out, err = eval_main(capsys, run_dir, *args)
        assert code == 2 and "per episode" not in out and len(err.strip().splitlines()) == 1, (args, err)
        assert err.startswith("plas-eval: error: ") and words in err, (args, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "afile"] and not any(
        (tmp_path / "adir").iterdir()
    )


class Marker:
    """Unpickling this would create a folder: a policy file must never run what it holds."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return os.mkdir, (str(self.path),)


def test_a_policy_file_with_a_pickled_object_is_refused_unexecuted(run_dir, tmp_path, capsys):
    record = torch.load(run_dir / "policy.pt", weights_only=True)
    marker = tmp_path / "executed"
    bad = tmp_path / "bad.pt"
    torch.save({**record, "extra": Marker(marker)}, bad)
    with pytest.raises(PolicyFileError, match="refused, it holds more than weights and plain values"):
        plas.load_policy(bad)
    assert not marker.exists()
    code, _, err = eval_main(capsys, bad)
    assert code == 2 and len(err.strip().splitlines()) == 1 and not marker.exists()
    assert err.startswith(f"plas-eval: error: {bad}: refused")
    # other files that are not policy files: one line each
    torch.save({"actor": {}}, tmp_path / "other.pt")
    with pytest.raises(PolicyFileError, match="not a plas policy file"):
        plas.load_policy(tmp_path / "other.pt")
    torch.save({k: v for k, v in record.items() if k != "decoder"}, tmp_path / "partial.pt")
    with pytest.raises(PolicyFileError, match="lacks decoder"):
        plas.load_policy(tmp_path / "partial.pt")
    with pytest.raises(PolicyFileError, match="no such policy file"):
        plas.load_policy(tmp_path)


def test_console_log_holds_the_runs_output(run_dir):
    text = (run_dir / "console.log").read_text()
    assert "\r" not in text
    for line in ("[plas] dataset hopper-medium", "[plas] CVAE phase: trained and cached",
                 "[plas] decoder baseline (z = 0)", "[plas] completed: dataset hopper-medium"):
        assert line in text, line
    bars = [x for x in text.splitlines() if x.lstrip().startswith(("cvae:", "policy:"))]
    assert any("cvae: 100%" in b for b in bars) and any("policy: 100%" in b and "50/50" in b for b in bars)


def test_console_file_keeps_the_last_state_of_a_redrawn_line(tmp_path):
    sink = ConsoleFile([tmp_path / "a.log", tmp_path / "b.log"], every=3600)
    sink.write("stdout", "first line\nsecond ")
    sink.write("stderr", "\rbar 1%\rbar 50%")
    sink.write("stdout", "half\n")
    sink.write("stderr", "\rbar 100%\n")
    sink.write("stderr", "\rlast bar 10%")
    sink.close()
    expected = "first line\nsecond half\nbar 100%\nlast bar 10%\n"
    assert (tmp_path / "a.log").read_text() == (tmp_path / "b.log").read_text() == expected
    now = ConsoleFile([tmp_path / "c.log"], every=0)  # a state kept at every redraw
    now.write("stderr", "\rbar 1%\rbar 2%\rbar 3%")
    now.close()
    assert (tmp_path / "c.log").read_text().splitlines()[-1] == "bar 3%"


def test_a_latent_plus_p_policy_round_trips_and_acts_on_dict_observations(tmp_path):
    """Without a run: a policy with a perturbation layer saved and loaded acts as the network it came from,
    and dict observations are flattened in the recorded layout's order."""
    torch.manual_seed(0)
    cvae = CVAE(5, 2, 4, [16, 16], max_action=2.0)
    actor = LatentActor(5, 4, [8], max_latent_action=0.5)
    policy = LatentPolicy(actor, cvae, Perturbation(5, 2, [8, 8], epsilon=0.05, max_action=2.0))
    save_policy(tmp_path / "p.pt", policy, env_id=None, dataset="synthetic")
    loaded = plas.load_policy(tmp_path / "p.pt")
    assert loaded.info["epsilon"] == 0.05 and loaded.info["perturbation_hidden"] == [8, 8]
    obs = np.random.default_rng(0).normal(size=(6, 5)).astype(np.float32)
    with torch.no_grad():
        expected = policy(torch.as_tensor(obs)).numpy()
    assert np.array_equal(loaded.act(obs), expected)
    # the same weights with a dict layout, as a goal-conditioned env's would be recorded
    record = torch.load(tmp_path / "p.pt", weights_only=True)
    record["obs_layout"] = [{"key": "achieved_goal", "shape": [2]}, {"key": "observation", "shape": [3]}]
    torch.save(record, tmp_path / "dict.pt")
    goal = plas.load_policy(tmp_path / "dict.pt")
    as_dict = {"observation": obs[:, 2:], "achieved_goal": obs[:, :2]}
    assert np.array_equal(goal.act(as_dict), expected)
    np.testing.assert_allclose(goal.act({k: v[1] for k, v in as_dict.items()}), expected[1], atol=1e-6)
    with pytest.raises(KeyError, match="lacks key 'achieved_goal'"):
        goal.act({"observation": obs[:, 2:]})
    record["actor"]["net.0.weight"] = torch.zeros(3, 3)
    torch.save(record, tmp_path / "misshaped.pt")
    with pytest.raises(PolicyFileError, match="the actor weights do not fit the sizes it records"):
        plas.load_policy(tmp_path / "misshaped.pt")


def test_console_log_tees_prints_logging_and_a_failures_traceback(tmp_path, capsys):
    import logging

    log = tmp_path / "console.log"
    with pytest.raises(ValueError), console_log([log]):
        print("a line")
        print("to stderr", file=sys.stderr)
        logging.getLogger("plas.test").warning("a record")
        raise ValueError("the failure")
    text = log.read_text()
    assert text.startswith("a line\nto stderr\n") and "[plas.test][WARNING] - a record" in text
    assert "Traceback" in text and "ValueError: the failure" in text
    assert capsys.readouterr().out == "a line\n"  # the console itself still gets everything
    assert sys.stdout is not None and not hasattr(sys.stdout, "sink")  # restored after the block
