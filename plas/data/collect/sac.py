"""The behaviour agent's training run: stable-baselines3 SAC with checkpoints at episode ends, resume,
progress, and the medium / expert points (policy snapshots and the replay data up to the medium point)."""

from __future__ import annotations

import json
import time
import zipfile
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from plas.data.collect.preflight import CollectError
from plas.data.collect.record import (
    COLUMNS,
    ChunkStore,
    Recorder,
    concat,
    cut,
    episode_returns,
    make_env,
    to_arrays,
)
from plas.utils import atomic_write_bytes, atomic_write_json


def evaluate(model, env_id: str, episodes: int, seed: int, max_episode_steps: int) -> list[float]:
    """Deterministic episodes; episode i resets with seed + 10000 + i so evaluations compare checkpoints."""
    env = make_env(env_id, max_episode_steps)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + 10_000 + i)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return returns


def load_sac(path: Path, env_id: str, max_episode_steps: int, agent: dict, env=None):
    """SAC.load without unpickling. SB3 keeps some attributes of a model cloudpickled in the zip's `data`, and
    unpickling runs whatever a (tampered) file names; its tensors it loads with weights_only. Every pickled
    attribute is given here instead (custom_objects), rebuilt from what plas knows of the run: a zip holding
    any other pickled attribute is refused in one line, unread."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.buffers import ReplayBuffer

    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as e:
        raise CollectError(f"{path}: not a stable-baselines3 model file ({e}); delete it to train "
                           "again") from None
    pickled = {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v} if isinstance(
        data, dict) else set()
    spaces = env if env is not None else make_env(env_id, max_episode_steps)
    rebuilt = {
        "policy_class": SAC.policy_aliases["MlpPolicy"], "replay_buffer_class": ReplayBuffer,
        "observation_space": spaces.observation_space, "action_space": spaces.action_space,
        # SB3 turns the int into its TrainFreq when it sets the model up
        "train_freq": int(agent["train_freq"]),
        # recomputed by SB3 from learning_rate, or reset before training (force_reset), or unused by predict
        "lr_schedule": None, "_last_obs": None, "_last_original_obs": None, "_last_episode_starts": None,
        "ep_info_buffer": None, "ep_success_buffer": None,
    }
    if env is None:
        spaces.close()
    unknown = sorted(pickled - set(rebuilt))
    if unknown:
        raise CollectError(f"{path}: holds pickled {', '.join(unknown)}, which plas does not rebuild; "
                           "refused unread (loading it would run code it names); delete it to train again")
    return SAC.load(path, env=env, device=str(agent["device"]),
                    custom_objects={k: rebuilt[k] for k in pickled})


def quiet_logger():
    """An SB3 logger that writes nowhere: plas records the run itself (state.json, evaluations, progress)."""
    from stable_baselines3.common.logger import Logger

    return Logger(folder=None, output_formats=[])


def _save_model(model, path: Path) -> None:
    atomic_write_bytes(path, lambda f: model.save(f))  # SB3 leaves the replay buffer out of the zip


class TrainingRun:
    """One SAC training run in `folder`: state.json (written last, atomically) counts the steps of the last
    checkpoint; model-<step>.zip and records/ chunks hold the agent and every env step up to it. The SB3
    replay buffer is rebuilt from the records on resume, so it is never saved twice."""

    def __init__(self, folder: Path, env_id: str, seed: int, agent: dict, eval_every: int, eval_episodes: int,
                 checkpoint_every: int, max_episode_steps: int, medium_target: float):
        self.folder = Path(folder)
        self.env_id, self.seed, self.agent = env_id, int(seed), dict(agent)
        self.eval_every, self.eval_episodes = int(eval_every), int(eval_episodes)
        self.checkpoint_every, self.max_episode_steps = int(checkpoint_every), int(max_episode_steps)
        self.medium_target = float(medium_target)
        self.state_path = self.folder / "state.json"
        self.records = ChunkStore(self.folder / "records")

    # ---- state ---------------------------------------------------------------------------------------
    def state(self) -> dict:
        if self.state_path.is_file():
            return json.loads(self.state_path.read_text())
        return {"steps": 0, "evals": [], "medium": None, "expert": None, "seconds": 0.0}

    def _write_state(self, state: dict) -> None:
        atomic_write_json(state, self.state_path)

    @property
    def medium_policy(self) -> Path:
        return self.folder / "medium_policy.zip"

    @property
    def expert_policy(self) -> Path:
        return self.folder / "expert_policy.zip"

    def medium_replay(self) -> dict[str, np.ndarray]:
        with np.load(self.folder / "medium_replay.npz") as z:
            return {k: z[k.replace("/", "__")] for k in COLUMNS}

    # ---- training ------------------------------------------------------------------------------------
    def _new_model(self, vec_env):
        from stable_baselines3 import SAC

        a = self.agent
        return SAC("MlpPolicy", vec_env, learning_rate=float(a["learning_rate"]),
                   buffer_size=int(a["buffer_size"]), learning_starts=int(a["learning_starts"]),
                   batch_size=int(a["batch_size"]), tau=float(a["tau"]), gamma=float(a["gamma"]),
                   train_freq=int(a["train_freq"]), gradient_steps=int(a["gradient_steps"]),
                   policy_kwargs={"net_arch": list(a["net_arch"])}, seed=self.seed, device=str(a["device"]),
                   verbose=0)

    def _refill_buffer(self, model, data: dict[str, np.ndarray]) -> None:
        """Put the recorded steps into SB3's replay buffer (the newest buffer_size of them, as SB3 keeps)."""
        buf = model.replay_buffer
        n = len(data["observations"])
        keep = min(n, buf.buffer_size)
        rows = slice(n - keep, n)
        buf.observations[:keep, 0] = data["observations"][rows]
        buf.next_observations[:keep, 0] = data["next_observations"][rows]
        buf.actions[:keep, 0] = model.policy.scale_action(data["actions"][rows])
        buf.rewards[:keep, 0] = data["rewards"][rows]
        buf.dones[:keep, 0] = data["terminals"][rows] | data["timeouts"][rows]
        buf.timeouts[:keep, 0] = data["timeouts"][rows]
        buf.pos, buf.full = keep % buf.buffer_size, keep == buf.buffer_size

    def train(self, goal: str, max_steps: int, expert_target: float | None = None, progress: bool = True,
              medium_at_budget: bool = False) -> dict:
        """Train (or resume) until `goal` is met: 'medium' = an evaluation return >= the medium target,
        'expert' = >= expert_target; or until max_steps (then, for 'expert', the policy at the budget is the
        expert; for 'medium' with medium_at_budget, the policy and replay data at the budget are the medium
        point). Returns the state."""
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.vec_env import DummyVecEnv

        torch.set_num_threads(int(self.agent.get("torch_threads", 1)))
        self.folder.mkdir(parents=True, exist_ok=True)
        state = self.state()
        if goal == "expert" and state["expert"] and not self._done(state, goal, expert_target, max_steps):
            state["expert"] = None  # a larger step budget than last time: train on
        if self._done(state, goal, expert_target, max_steps):
            return self._finish(state, goal, medium_at_budget)
        recorder = Recorder(make_env(self.env_id, self.max_episode_steps))
        vec_env = DummyVecEnv([lambda: recorder])
        model_path = self.folder / f"model-{state['steps']}.zip"
        if state["steps"]:
            model = load_sac(model_path, self.env_id, self.max_episode_steps, self.agent, env=vec_env)
            model.set_random_seed(self.seed + state["steps"])  # fresh randomness after the checkpoint
            self._refill_buffer(model, self.records.load(state["steps"]))
            print(f"[plas-collect] resuming the SAC run in {self.folder} at step {state['steps']}",
                  flush=True)
        else:
            model = self._new_model(vec_env)
            self.records.load(0)  # drop chunks of a run that never reached its first checkpoint
        run = self
        start_wall = time.time() - float(state["seconds"])
        bar = tqdm(total=max_steps, initial=state["steps"], desc=f"SAC {self.env_id}", unit="step",
                   mininterval=2.0, dynamic_ncols=True, disable=not progress)

        class Hooks(BaseCallback):
            def __init__(self):
                super().__init__()
                self.last_ckpt = state["steps"]
                self.first_row = state["steps"]

            def _on_step(self) -> bool:
                step = self.model.num_timesteps
                bar.update(1)
                if step % run.eval_every == 0:
                    returns = evaluate(self.model, run.env_id, run.eval_episodes, run.seed,
                                       run.max_episode_steps)
                    mean = float(np.mean(returns))
                    state["evals"].append([step, mean])
                    bar.set_postfix_str(f"eval={mean:.0f}", refresh=False)
                    if state["medium"] is None and mean >= run.medium_target:
                        run._mark_medium(self.model, recorder, self.first_row, step, returns, state,
                                         start_wall)
                    reached = (goal == "medium" and state["medium"] is not None) or (
                        goal == "expert" and expert_target is not None and mean >= expert_target)
                    if reached:
                        if goal == "expert":
                            run._mark_expert(self.model, step, returns, state, "target return reached")
                        self._checkpoint(step, force=True)
                        return False  # stop learning: the goal is met
                if self.locals["dones"][0]:
                    self._checkpoint(step)
                return True

            def _checkpoint(self, step: int, force: bool = False) -> bool:
                if not force and step - self.last_ckpt < run.checkpoint_every:
                    return True
                run.records.append(self.first_row, recorder.take())
                _save_model(self.model, run.folder / f"model-{step}.zip")
                old = state["steps"]
                state.update(steps=step, seconds=time.time() - start_wall)
                run._write_state(state)
                if old:
                    (run.folder / f"model-{old}.zip").unlink(missing_ok=True)
                self.last_ckpt = self.first_row = step
                return True

        hooks = Hooks()
        try:
            remaining = max_steps - state["steps"]
            if remaining > 0:
                model.set_logger(quiet_logger())  # (SB3's default makes a /tmp/SB3-<time> folder per learn())
                model.learn(remaining, callback=hooks, reset_num_timesteps=False)
            if state["steps"] < model.num_timesteps and not self._done(state, goal, expert_target, max_steps):
                hooks._checkpoint(model.num_timesteps, force=True)  # the step budget ran out
            if goal == "expert" and state["expert"] is None:
                returns = evaluate(model, self.env_id, self.eval_episodes, self.seed, self.max_episode_steps)
                self._mark_expert(model, model.num_timesteps, returns, state, "step budget reached")
        finally:
            bar.close()
            vec_env.close()
        return self._finish(state, goal, medium_at_budget)

    def _finish(self, state: dict, goal: str, medium_at_budget: bool) -> dict:
        if goal == "medium" and state["medium"] is None and medium_at_budget:
            model = load_sac(self.folder / f"model-{state['steps']}.zip", self.env_id, self.max_episode_steps,
                             self.agent)
            returns = evaluate(model, self.env_id, self.eval_episodes, self.seed, self.max_episode_steps)
            self._mark_medium(model, Recorder(make_env(self.env_id, self.max_episode_steps)), state["steps"],
                              state["steps"], returns, state, time.time() - float(state["seconds"]))
            state["medium"]["why"] = "step budget reached"
            self._write_state(state)
        return state

    @staticmethod
    def _done(state: dict, goal: str, expert_target, max_steps: int) -> bool:
        if goal == "medium":
            return state["medium"] is not None or state["steps"] >= max_steps
        expert = state["expert"]
        return expert is not None and (expert["why"] == "target return reached"
                                       or expert["step"] >= max_steps)

    def _mark_medium(self, model, recorder: Recorder, first_row: int, step: int, returns, state, start_wall):
        """Snapshot at the medium point: the policy and every step so far (the medium-replay data)."""
        parts = [p] if (p := self.records.load(first_row)) is not None else []
        if len(recorder):
            parts.append(to_arrays(recorder.rows))  # the steps since the last checkpoint, still in memory
        whole = concat(parts)
        data = cut(whole, step)
        named = {k.replace("/", "__"): v for k, v in data.items()}
        atomic_write_bytes(self.folder / "medium_replay.npz", lambda f: np.savez(f, **named))
        _save_model(model, self.medium_policy)
        state["medium"] = {"step": step, "eval_return_mean": float(np.mean(returns)),
                           "eval_returns": [float(r) for r in returns],
                           "replay_return_mean": float(np.mean(episode_returns(whole) or [np.nan])),
                           "seconds": round(time.time() - start_wall, 1), "why": "target return reached"}
        self._write_state(state)

    def _mark_expert(self, model, step: int, returns, state, why: str) -> None:
        _save_model(model, self.expert_policy)
        state["expert"] = {"step": step, "eval_return_mean": float(np.mean(returns)),
                           "eval_returns": [float(r) for r in returns], "why": why}
        self._write_state(state)

