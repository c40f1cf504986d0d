"""The `plas-eval` command: evaluate a trained policy again, record videos of it, or export it.

RUN is a run directory or its policy.pt; the evaluation is the run's own (same env, episodes, reset seeds):

    plas-eval RUN                                        # the run's final evaluation again: the same returns
    plas-eval RUN --episodes 20 --seed 7 --json eval.json
    plas-eval RUN --video videos/ --video-episodes 0,1   # MP4s, headless (MUJOCO_GL=egl unless set)
    plas-eval RUN --export policy.ts --export policy.onnx   # TorchScript / ONNX modules; no evaluation
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings
from pathlib import Path

import numpy as np
import torch
from gymnasium.wrappers import RecordVideo

from plas.cli import fail
from plas.envs.evaluator import EVAL_SEED_OFFSET, Evaluator, env_dims, make_env
from plas.policy import Policy, PolicyFileError, load_policy, observation_layout
from plas.utils import atomic_write_bytes, first_line, resolve_device, unwritable

PROG = "plas-eval"
DEFAULT_EPISODES = 10  # for a policy whose run did not evaluate
CHECK_ROWS = 64  # observations an exported module is checked on against act()


def parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policy", metavar="RUN_DIR_OR_POLICY_FILE")
    parser.add_argument("--episodes", type=int, help="episodes (default: the run's eval.episodes)")
    parser.add_argument("--env-id",
                        help="Gymnasium id to evaluate in (default: the run's env); same spaces only")
    parser.add_argument("--seed", type=int, help=f"episode i resets with seed + {EVAL_SEED_OFFSET} + i "
                                                 "(default: the run's seed, as its evaluations)")
    parser.add_argument("--device", default="cpu", help="cpu (default), cuda or auto")
    parser.add_argument("--video", metavar="DIR", help="write DIR/episode-<i>.mp4 for the --video-episodes")
    parser.add_argument("--video-episodes", default="0", metavar="I,J,...",
                        help="the episodes to record (default: 0, the first)")
    parser.add_argument("--json", metavar="FILE", help="write the results as one JSON object")
    parser.add_argument("--export", action="append", metavar="FILE",
                        help="write the policy as a module: ONNX for FILE.onnx, else TorchScript "
                             "(repeatable); evaluates nothing")
    return parser.parse_args(argv)


def check_env(env_id: str, policy: Policy, max_episode_steps: int | None) -> None:
    """The env must take the policy's actions and give it observations of its size and layout."""
    try:
        env = make_env(env_id, max_episode_steps)
    except Exception as e:  # gymnasium raises several types for unknown ids / missing extras
        fail(PROG, f"cannot make env '{env_id}' ({first_line(e)})")
    try:
        obs_dim, action_dim, max_action = env_dims(env)
    except ValueError as e:
        fail(PROG, str(e))
    finally:
        env.close()
    info = policy.info
    if (obs_dim, action_dim) != (policy.obs_dim, policy.action_dim) or not math.isclose(max_action,
                                                                                        info["max_action"]):
        fail(PROG, f"env '{env_id}' has obs/action sizes {obs_dim}/{action_dim} with actions in "
                   f"[-{max_action:g}, {max_action:g}], but the policy ({info['path']}) takes "
                   f"{policy.obs_dim}/{policy.action_dim} with actions in [-{info['max_action']:g}, "
                   f"{info['max_action']:g}]")
    layout = observation_layout(env_id, obs_dim)
    if layout != info["obs_layout"]:
        fail(PROG, f"env '{env_id}' lays its observation out as {[x['key'] for x in layout]}, the policy as "
                   f"{[x['key'] for x in info['obs_layout']]}")


def video_episodes(text: str, episodes: int) -> list[int]:
    try:
        chosen = sorted({int(x) for x in text.split(",") if x.strip()})
    except ValueError:
        fail(PROG, f"--video-episodes expects episode numbers like 0,2, got '{text}'")
    if not chosen or chosen[0] < 0 or chosen[-1] >= episodes:
        fail(PROG, f"--video-episodes {text}: episodes are numbered 0 to {episodes - 1}")
    return chosen


def recording_env(env_id: str, max_episode_steps: int | None, folder: Path, chosen: list[int]):
    """Episode i's env: a plain one, or for a chosen episode one that renders (rgb_array) into an MP4 with
    Gymnasium's RecordVideo (rendering does not change the dynamics, so the returns are the same)."""
    def episode_env(i: int):
        if i not in chosen:
            return make_env(env_id, max_episode_steps)
        env = make_env(env_id, max_episode_steps, render_mode="rgb_array")
        return RecordVideo(env, str(folder), episode_trigger=lambda n: n == 0, name_prefix=f"episode-{i}")
    return episode_env


def evaluate(policy: Policy, env_id: str, episodes: int, seed: int, max_episode_steps: int | None,
             video: Path | None, chosen: list[int]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(returns, episode lengths, video files) of `episodes` episodes, as the run's evaluations ran them."""
    episode_env = None
    if video is not None:
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless; read when the first renderer is made
        video.mkdir(parents=True, exist_ok=True)
        episode_env = recording_env(env_id, max_episode_steps, video, chosen)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Overwriting existing videos.*")
        try:
            evaluator = Evaluator(env_id, episodes, seed, policy.device, max_episode_steps, episode_env)
            try:
                returns = evaluator(policy)
            finally:
                evaluator.close()  # RecordVideo writes its file here
        except Exception as e:
            if video is None:
                raise
            fail(PROG, f"recording with MUJOCO_GL={os.environ.get('MUJOCO_GL')} failed ({type(e).__name__}: "
                       f"{str(e).splitlines()[0] if str(e) else ''}); try MUJOCO_GL=osmesa or egl "
                       "(docs/OUTPUTS.md)")
    files = []
    for i in chosen if video is not None else []:
        written = video / f"episode-{i}-episode-0.mp4"
        written.replace(video / f"episode-{i}.mp4")
        files.append(str(video / f"episode-{i}.mp4"))
    return returns, evaluator.lengths.copy(), files


def export(policy: Policy, files: list[str]) -> None:
    """Write each file and check it against act() on random observations."""
    obs = np.random.default_rng(0).normal(size=(CHECK_ROWS, policy.obs_dim)).astype(np.float32)
    expected = policy.act(obs)
    for name in files:
        path = Path(name)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".onnx":
            try:
                policy.export_onnx(path)
            except ImportError as e:
                fail(PROG, f"ONNX export needs the export extra: pip install -e '.[export]' ({e})")
            try:
                import onnxruntime
            except ImportError:
                print(f"[{PROG}] wrote {path} (ONNX; not checked: onnxruntime is not installed)")
                continue
            session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
            got, kind = session.run(None, {"obs": obs})[0], "ONNX"
        else:
            policy.export_torchscript(path)
            module = torch.jit.load(str(path), map_location=policy.device)
            got = module(torch.as_tensor(obs, device=policy.device)).detach().cpu().numpy()
            kind = "TorchScript"
        print(f"[{PROG}] wrote {path} ({kind}: obs batch (n, {policy.obs_dim}) -> actions (n, "
              f"{policy.action_dim}); on {CHECK_ROWS} observations it differs from act() by at most "
              f"{float(np.abs(got - expected).max()):.3g})")


def check_outputs(args: argparse.Namespace) -> None:
    """Every file or folder the command will write must be makeable, checked before anything is evaluated."""
    places = [("--video", Path(args.video), True)] if args.video else []
    places += [("--json", Path(args.json), False)] if args.json else []
    places += [("--export", Path(name), False) for name in args.export or []]
    for option, path, is_folder in places:
        if is_folder and path.exists() and not path.is_dir():
            fail(PROG, f"{option} {path}: not a directory (it names the folder the MP4s go to)")
        if not is_folder and path.is_dir():
            fail(PROG, f"{option} {path}: is a directory (give a file name)")
        if problem := unwritable(path if is_folder else path.parent):
            fail(PROG, f"{option} {path}: cannot be written ({problem})")


def normalised(returns: np.ndarray, refs: list | None) -> np.ndarray | None:
    if not refs:
        return None
    lo, hi = refs
    return 100.0 * (returns - lo) / (hi - lo)


def main(argv: list[str] | None = None) -> None:
    args = parse(argv)
    try:
        device = resolve_device(args.device)
    except (ValueError, RuntimeError) as e:
        fail(PROG, f"--device {args.device}: {first_line(e, 'not a device')}")
    try:
        policy = load_policy(args.policy, device)
    except (PolicyFileError, ValueError, RuntimeError) as e:
        fail(PROG, str(e))
    info = policy.info
    if args.export and (args.video or args.json or args.episodes is not None):
        fail(PROG, "--export writes files and evaluates nothing: run plas-eval again without it to evaluate")
    check_outputs(args)
    try:
        run(args, policy, info)
    except OSError as e:  # a place the checks could not foresee (/proc, a full disk): one line, no traceback
        fail(PROG, f"{e.filename}: {e.strerror}" if e.filename and e.strerror else f"{type(e).__name__}: {e}")


def run(args: argparse.Namespace, policy: Policy, info: dict) -> None:
    if args.export:
        export(policy, args.export)
        return
    env_id = args.env_id or info.get("env_id")
    if not env_id:
        fail(PROG, f"the policy {info['path']} records no env (its run did not evaluate): give --env-id")
    same_env = env_id == info.get("env_id")
    max_steps = info.get("max_episode_steps") if same_env else None
    episodes = (args.episodes if args.episodes is not None
                else int(info.get("eval_episodes") or DEFAULT_EPISODES))
    if episodes < 1:
        fail(PROG, f"--episodes must be at least 1, got {episodes}")
    seed = args.seed if args.seed is not None else int(info.get("seed") or 0)
    check_env(env_id, policy, max_steps)
    chosen = video_episodes(args.video_episodes, episodes) if args.video else []
    video = Path(args.video) if args.video else None
    returns, lengths, videos = evaluate(policy, env_id, episodes, seed, max_steps, video, chosen)
    scores = normalised(returns, info.get("reference_returns") if same_env else None)
    report = {
        "policy": info["path"], "dataset": info.get("dataset"),
        "settings_digest": info.get("settings_digest"),
        "env_id": env_id, "episodes": episodes, "seed": seed, "max_episode_steps": max_steps,
        "return_mean": float(returns.mean()), "return_std": float(returns.std()),
        "normalized_score_mean": None if scores is None else float(scores.mean()),
        "normalized_score_std": None if scores is None else float(scores.std()),
        "returns": returns.tolist(), "normalized_scores": None if scores is None else scores.tolist(),
        "episode_lengths": lengths.tolist(), "videos": videos,
        "run_final_evaluation": info.get("final_evaluation"),
    }
    print_report(report, same_env and episodes == info.get("eval_episodes") and seed == info.get("seed"))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)  # (a full disk: the old report stays whole)
        atomic_write_bytes(Path(args.json), lambda f: f.write((json.dumps(report, indent=2) + "\n").encode()))


def print_report(report: dict, as_the_run: bool) -> None:
    score = report["normalized_score_mean"]
    print(f"[{PROG}] {report['policy']} (dataset {report['dataset']}) in {report['env_id']}, "
          f"{report['episodes']} episodes, seed {report['seed']}")
    print(f"[{PROG}]   return {report['return_mean']:.2f} +- {report['return_std']:.2f}"
          + ("" if score is None
             else f", normalised score {score:.2f} +- {report['normalized_score_std']:.2f}"))
    print(f"[{PROG}]   per episode: " + " ".join(f"{r:.2f}" for r in report["returns"]))
    final = report["run_final_evaluation"]
    if as_the_run and final:
        same = math.isclose(final["return_mean"], report["return_mean"], rel_tol=1e-9, abs_tol=1e-9)
        print(f"[{PROG}]   the run's final evaluation (same env, episodes, seeds): {final['return_mean']:.2f}"
              + (" (the same)" if same else " (differs: another device or library version?)"))
    for path in report["videos"]:
        print(f"[{PROG}]   video {path}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
