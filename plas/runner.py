"""One PLAS run: validate everything, CVAE phase (or reuse a cached CVAE), policy phase with periodic
evaluation and checkpoints, and the run directory's files (eval.csv, train_log.jsonl, summary.json)."""

from __future__ import annotations

import csv
import hashlib
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from plas.algorithm import CVAE, CVAETrainer, PolicyTrainer
from plas.data import DatasetError, TensorBuffer, Transitions
from plas.datasets import fingerprint, load_transitions
from plas.evaluation import Evaluator, env_dims, make_env
from plas.scores import reference_scores
from plas.settings import SettingError, validate
from plas.utils import (
    atomic_torch_save,
    atomic_write_bytes,
    atomic_write_json,
    file_lock,
    flush_denormals,
    resolve_device,
    resolve_path,
    set_seed,
)

EVAL_COLUMNS = ("step", "return_mean", "return_std", "normalized_score", "episodes", "wall_seconds")


def reference_returns(ds: DictConfig, announce: bool = False) -> tuple[float, float] | None:
    """(REF_MIN, REF_MAX) for a dataset config: explicit dataset.ref_*, else a Minari dataset's metadata, else
    D4RL's by name; None when there are none (runs then report no normalised score)."""
    if ds.ref_min_score is not None:
        return float(ds.ref_min_score), float(ds.ref_max_score)
    if ds.get("minari_id") and not ds.get("path"):  # the Minari dataset's metadata, else D4RL's by name
        from plas.minari_source import references

        found = references(ds)
        if found is not None and announce:
            print(f"[plas] reference returns {found[0]} from the {found[1]}", flush=True)
        return found[0] if found else None
    try:
        return reference_scores(str(ds.name))
    except KeyError:
        return None


class Prepared:
    """Everything checked and loaded before any training: settings, data, env dimensions, references."""

    def __init__(self, cfg: DictConfig):
        validate(cfg)
        self.cfg = cfg
        ds = cfg.dataset
        self.data, self.files = load_transitions(ds)
        self.max_action = float(ds.max_action)
        self.ref = reference_returns(ds, announce=True)
        if ds.env_id and cfg.eval.episodes > 0:
            try:
                env = make_env(str(ds.env_id), ds.get("max_episode_steps"))
            except Exception as e:  # gymnasium raises several types for unknown ids / missing extras
                raise SettingError(f"setting 'dataset.env_id': cannot make env '{ds.env_id}' ({e})") from None
            obs_dim, act_dim, env_max_action = env_dims(env)
            env.close()
            if (obs_dim, act_dim) != (self.data.obs_dim, self.data.action_dim):
                raise DatasetError(
                    f"dataset '{ds.name}' ({', '.join(self.files)}) has obs/action sizes {self.data.obs_dim}/"
                    f"{self.data.action_dim} but env '{ds.env_id}' has {obs_dim}/{act_dim}")
            if not math.isclose(env_max_action, self.max_action):
                raise SettingError(f"setting 'dataset.max_action' is {self.max_action} but env '{ds.env_id}' "
                                   f"has actions in [-{env_max_action}, {env_max_action}]")
            self.evaluate = True
        else:
            self.evaluate = False
        self.fingerprint = fingerprint(self.data)

    def normalize(self, raw: float) -> float | None:
        if self.ref is None:
            return None
        lo, hi = self.ref
        return 100.0 * (raw - lo) / (hi - lo)


def cvae_key(fp: str, cfg: DictConfig, obs_dim: int, action_dim: int, max_action: float) -> str:
    """What a trained CVAE depends on: the data, the CVAE settings, the seed (and the device type, since
    CPU and CUDA runs draw different random numbers)."""
    spec = {"data": fp, "cvae": OmegaConf.to_container(cfg.cvae, resolve=True), "seed": int(cfg.seed),
            "obs_dim": obs_dim, "action_dim": action_dim, "max_action": max_action}
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:20]


def _floats(metrics: dict[str, torch.Tensor]) -> dict[str, float]:
    values = torch.stack(list(metrics.values())).tolist()  # one host sync for all of them
    return dict(zip(metrics.keys(), values, strict=True))


class Diverged(RuntimeError):
    pass


class Pruned(Exception):
    """Raised by an on_eval hook (an Optuna trial's pruner) to stop the run early: status `pruned`."""

    def __init__(self, step: int, message: str):
        super().__init__(message)
        self.step = step


class Run:
    def __init__(self, cfg: DictConfig, run_dir: Path, prepared: Prepared, on_eval=None):
        self.cfg, self.run_dir, self.p = cfg, Path(run_dir), prepared
        self.on_eval = on_eval  # called as on_eval(step, eval_row, evaluation_index); may raise Pruned
        self.device = resolve_device(str(cfg.device))
        self.start = time.time()
        self.log_path = self.run_dir / "train_log.jsonl"
        self.ckpt_path = self.run_dir / "checkpoints" / "policy.pt"
        d = prepared.data
        self.latent_dim = int(cfg.cvae.latent_dim or 2 * d.action_dim)

    # ---- outputs -------------------------------------------------------------------------------------
    def log(self, row: dict) -> None:
        with open(self.log_path, "a") as f:
            f.write(json.dumps(row) + "\n")

    def write_eval_csv(self, rows: list[dict]) -> None:
        def write(f):
            text = ",".join(EVAL_COLUMNS) + "\n" + "".join(
                ",".join("" if r[c] is None else repr(r[c]) for c in EVAL_COLUMNS) + "\n" for r in rows)
            f.write(text.encode())
        atomic_write_bytes(self.run_dir / "eval.csv", write)

    def summary(self, status: str, evals: list[dict], cvae_reused: bool | None, policy_step: int,
                error: str | None = None, cvae_key_: str | None = None) -> dict:
        cfg, k = self.cfg, int(self.cfg.eval.last_k)
        last = evals[-1] if evals else None
        norm = [e["normalized_score"] for e in evals[-k:] if e["normalized_score"] is not None]
        rets = [e["return_mean"] for e in evals[-k:]]
        out = {
            "dataset": str(cfg.dataset.name), "env_id": cfg.dataset.env_id, "seed": int(cfg.seed),
            "max_latent_action": float(cfg.policy.max_latent_action),
            "epsilon": float(cfg.perturbation.epsilon), "status": status,
            "final_return": last["return_mean"] if last else None,
            "final_normalized_score": last["normalized_score"] if last else None,
            "last_k": k, "last_k_return": float(np.mean(rets)) if rets else None,
            "last_k_normalized_score": float(np.mean(norm)) if norm else None,
            "cvae_reused": cvae_reused, "cvae_key": cvae_key_, "policy_steps_done": policy_step,
            "policy_steps": int(cfg.policy.steps), "cvae_steps": int(cfg.cvae.steps),
            "transitions": len(self.p.data), "dataset_files": self.p.files,
            "wall_seconds": round(time.time() - self.start, 3), "device": str(self.device), "error": error,
        }
        atomic_write_json(out, self.run_dir / "summary.json")
        return out

    # ---- phases --------------------------------------------------------------------------------------
    def cvae_phase(self, buffer: TensorBuffer) -> tuple[CVAE, bool, str]:
        cfg, d = self.cfg, self.p.data
        key = cvae_key(self.p.fingerprint, cfg, d.obs_dim, d.action_dim, self.p.max_action)
        cache_dir = resolve_path(cfg.cvae_cache_dir)
        path, partial = cache_dir / f"cvae-{key}.pt", cache_dir / f"cvae-{key}.partial.pt"
        cvae = CVAE(d.obs_dim, d.action_dim, self.latent_dim, list(cfg.cvae.hidden), self.p.max_action)
        cvae.to(self.device)
        with file_lock(cache_dir / f"cvae-{key}.lock"):  # one job trains it; the others wait, then reuse it
            if path.is_file():
                cvae.load_state_dict(torch.load(path, map_location=self.device)["cvae"])
                print(f"[plas] CVAE phase: reusing cached CVAE {path}", flush=True)
                return cvae, True, key
            trainer = CVAETrainer(cvae, cfg.cvae.lr, cfg.cvae.kl_weight,
                                  precision=str(cfg.cvae.precision))
            step = 0
            if partial.is_file():  # an interrupted CVAE phase resumes where it stopped
                state = torch.load(partial, map_location=self.device, weights_only=False)
                trainer.load_state_dict(state["trainer"])
                buffer.generator.set_state(state["generator"])
                torch.set_rng_state(state["torch_rng"])
                step = int(state["step"])
                print(f"[plas] CVAE phase: resuming from step {step} ({partial})", flush=True)
            self._train_loop("cvae", trainer, buffer, int(cfg.cvae.batch_size), int(cfg.cvae.steps), step,
                             lambda s: atomic_torch_save({"trainer": trainer.state_dict(), "step": s,
                                                          "generator": buffer.generator.get_state(),
                                                          "torch_rng": torch.get_rng_state()}, partial))
            atomic_torch_save({"cvae": cvae.state_dict(), "key": key, "dataset": str(cfg.dataset.name),
                               "settings": OmegaConf.to_container(cfg.cvae, resolve=True)}, path)
            partial.unlink(missing_ok=True)
            print(f"[plas] CVAE phase: trained and cached {path}", flush=True)
        return cvae, False, key

    def _train_loop(self, phase, trainer, buffer, batch_size, steps, start_step, save, on_step=None):
        cfg = self.cfg
        log_every, ckpt_every = int(cfg.log.every), int(cfg.checkpoint.every)
        bar = tqdm(total=steps, initial=start_step, desc=f"{phase:>6}", unit="step", mininterval=1.0,
                   dynamic_ncols=True)
        latest = ""
        for step in range(start_step + 1, steps + 1):
            metrics = trainer.update(buffer.sample(batch_size))
            if step % log_every == 0 or step == steps:
                values = _floats(metrics)
                if not all(math.isfinite(v) for v in values.values()):
                    bar.close()
                    raise Diverged(f"{phase} phase diverged at step {step}: {values}")
                self.log({"phase": phase, "step": step, **values})
                latest = f"loss={next(iter(values.values())):.4g}"
            try:
                extra = on_step(step) if on_step else None
            except Pruned:
                bar.close()
                raise
            if extra:
                latest = f"{latest} {extra}"
            if step % log_every == 0 or extra:
                bar.set_postfix_str(latest, refresh=False)
            if step % ckpt_every == 0 and step < steps:
                save(step)
            bar.update(1)
        bar.close()

    def policy_phase(self, cvae: CVAE, buffer: TensorBuffer, evals: list[dict]) -> int:
        cfg, d = self.cfg, self.p.data
        pc = cfg.policy
        trainer = PolicyTrainer(cvae, d.obs_dim, d.action_dim, hidden=list(pc.hidden),
                                perturbation_hidden=list(cfg.perturbation.hidden),
                                max_latent_action=pc.max_latent_action, epsilon=cfg.perturbation.epsilon,
                                actor_lr=pc.actor_lr, critic_lr=pc.critic_lr, discount=pc.discount,
                                tau=pc.tau, lmbda=pc.lmbda, precision=str(pc.precision))
        step = 0
        if self.ckpt_path.is_file():
            state = torch.load(self.ckpt_path, map_location=self.device, weights_only=False)
            trainer.load_state_dict(state["trainer"])
            buffer.generator.set_state(state["generator"])
            torch.set_rng_state(state["torch_rng"])
            step = int(state["step"])
            evals[:] = state["evals"]
            self._truncate_log("policy", step)
            print(f"[plas] policy phase: resuming from step {step} ({self.ckpt_path})", flush=True)
        evaluator = (Evaluator(str(cfg.dataset.env_id), int(cfg.eval.episodes), int(cfg.seed), self.device,
                               cfg.dataset.get("max_episode_steps")) if self.p.evaluate else None)

        def save(s: int) -> None:
            atomic_torch_save({"trainer": trainer.state_dict(), "step": s, "evals": evals,
                               "generator": buffer.generator.get_state(), "torch_rng": torch.get_rng_state()},
                              self.ckpt_path)

        def evaluate(s: int) -> str | None:
            if evaluator is None or (s % int(cfg.eval.every) != 0 and s != int(pc.steps)):
                return None
            returns = evaluator(trainer.policy)
            row = {"step": s, "return_mean": float(returns.mean()), "return_std": float(returns.std()),
                   "normalized_score": self.p.normalize(float(returns.mean())), "episodes": len(returns),
                   "wall_seconds": round(time.time() - self.start, 3)}
            evals.append(row)
            self.write_eval_csv(evals)
            if self.on_eval is not None:
                self.on_eval(s, row, len(evals))
            score = row["normalized_score"]
            return f"eval={row['return_mean']:.1f}" + (f" ({score:.1f})" if score is not None else "")

        try:
            self._train_loop("policy", trainer, buffer, int(pc.batch_size), int(pc.steps), step, save, evaluate)
        except Pruned:
            if evaluator is not None:  # trials may run one after another in one process: free the envs
                evaluator.close()
            raise
        save(int(pc.steps))
        torch.save(trainer.policy.state_dict(), self.run_dir / "checkpoints" / "final_policy.pt")
        if evaluator is not None:
            evaluator.close()
        return int(pc.steps)

    def _truncate_log(self, phase: str, step: int) -> None:
        """After a resume, drop log rows written after the checkpoint (they will be written again)."""
        if not self.log_path.is_file():
            return
        rows = [json.loads(line) for line in self.log_path.read_text().splitlines() if line.strip()]
        keep = [r for r in rows if not (r["phase"] == phase and r["step"] > step)]
        atomic_write_bytes(self.log_path, lambda f: f.write("".join(json.dumps(r) + "\n" for r in keep).encode()))

    def execute(self) -> dict:
        cfg = self.cfg
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "checkpoints").mkdir(exist_ok=True)
        set_seed(int(cfg.seed))
        evals: list[dict] = []
        self.summary("running", evals, None, 0)
        buffer = TensorBuffer.from_transitions(self.p.data, device=self.device, seed=int(cfg.seed))
        print(f"[plas] dataset {cfg.dataset.name}: {len(buffer)} transitions from {', '.join(self.p.files)} "
              f"on {self.device}", flush=True)
        cvae_reused, key, step = None, None, 0
        try:
            cvae, cvae_reused, key = self.cvae_phase(buffer)
            set_seed(int(cfg.seed) + 1)  # the policy phase's randomness does not depend on the CVAE's origin
            buffer.generator.manual_seed(int(cfg.seed) + 1)
            step = self.policy_phase(cvae, buffer, evals)
        except Diverged as e:
            print(f"[plas] {e}", flush=True)
            return self.summary("diverged", evals, cvae_reused, step, str(e), key)
        except Pruned as e:
            print(f"[plas] {e}", flush=True)
            return self.summary("pruned", evals, cvae_reused, e.step, str(e), key)
        except BaseException as e:
            self.summary("failed", evals, cvae_reused, step, f"{type(e).__name__}: {e}", key)
            raise
        return self.summary("completed", evals, cvae_reused, step, None, key)


def already_completed(run_dir: Path) -> dict | None:
    path = Path(run_dir) / "summary.json"
    if path.is_file():
        summary = json.loads(path.read_text())
        if summary.get("status") == "completed":
            return summary
    return None


def run(cfg: DictConfig, run_dir: Path, on_eval=None) -> dict:
    """Validate and load (raising SettingError / DatasetError before anything is written), then train.
    on_eval(step, eval_row, evaluation_index), if given, sees each evaluation and may raise Pruned."""
    done = already_completed(run_dir)
    if done is not None:
        print(f"[plas] {run_dir} already completed; skipping (delete summary.json to run it again)", flush=True)
        return done
    prepared = Prepared(cfg)
    if cfg.flush_denormals:
        flush_denormals(True)  # process-wide; see plas.utils.flush_denormals
    return Run(cfg, run_dir, prepared, on_eval).execute()


def read_eval_csv(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


__all__ = ["run", "Prepared", "Run", "Transitions", "read_eval_csv", "EVAL_COLUMNS"]
