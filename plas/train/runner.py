"""The run pipeline: check everything (`RunInputs`, `Run.check`), then in one order for a single run or for K
batched members (`train`): seeding, the CVAE phase (trained or reused from the cache), the decoder baseline,
the policy's seeding, the policy phase with its evaluation schedule and checkpoints, and the summary. Each run
directory's files are written by `RunDirectory`; where a run stands is its `RunState`; how it ends is decided
by `plas.train.outcome.ending`."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig

from plas.algo import make_policy_trainer
from plas.algo.fast.batched import BatchedPolicyTrainer, own_storage
from plas.algo.fast.policy import FastPolicyTrainer
from plas.algo.networks import CVAE, LatentPolicy
from plas.algo.plas import PolicyTrainer
from plas.config import Config, SettingError, settings_digest
from plas.data.batch import TensorBuffer
from plas.data.sources import behaviour_returns
from plas.envs.evaluator import Evaluator
from plas.files import set_aside
from plas.policy import save_policy
from plas.train.baseline import decoder_baseline
from plas.train.completion import completed
from plas.train.cvae_cache import check_cache_entries, cvae_key, cvae_phase
from plas.train.interrupt import Interrupted
from plas.train.loop import Diverged, check_finite, check_tensors, to_floats, train_loop
from plas.train.modes import check_device_settings, step_function, use_device
from plas.train.outcome import ending
from plas.train.prepare import RunInputs, typed
from plas.train.provenance import now, provenance
from plas.train.run_dir import CHECKPOINTS, RunDirectory, RunRefused
from plas.train.tracking import Tracking
from plas.utils import flush_denormals, resolve_device, resolve_path, set_seed, unwritable

CHECKPOINT_KEYS = ("trainer", "step", "evals", "generator", "torch_rng")  # and "run", its identity


@dataclass
class RunState:
    """Where one run (or one batched member) stands: its summary.json is written from it."""

    phase: str = "start"  # start, cvae, policy, done
    step: int = 0  # the policy steps the summary reports done
    evals: list[dict] = field(default_factory=list)
    cvae_key: str | None = None
    cvae_reused: bool | None = None
    status: str = "running"
    error: str | None = None


def make_evaluator(cfg: Config, inputs: RunInputs, device: torch.device) -> Evaluator | None:
    if not inputs.evaluate:
        return None
    return Evaluator(cfg.dataset.env_id, cfg.eval.episodes, cfg.seed, device, cfg.dataset.max_episode_steps)


def evaluation_row(step: int, returns: np.ndarray, inputs: RunInputs, start: float) -> dict:
    """One row of eval.csv."""
    return {"step": step, "return_mean": float(returns.mean()), "return_std": float(returns.std()),
            "normalized_score": inputs.normalize(float(returns.mean())), "episodes": len(returns),
            "wall_seconds": round(time.time() - start, 3)}


def policy_checkpoint(trainer: PolicyTrainer, step: int, evals: list[dict], generator: torch.Generator,
                      identity: dict) -> dict:
    """Everything a resume needs, as tensors, numbers and strings (it loads with weights_only=True), and the
    identity of the run it belongs to."""
    return {"trainer": trainer.state_dict(), "step": step, "evals": evals, "generator": generator.get_state(),
            "torch_rng": torch.get_rng_state(), "run": identity}


def restore_checkpoint(state: dict, run: Run, trainer: PolicyTrainer, generator: torch.Generator) -> int:
    """policy_checkpoint's inverse: the trainer, the batch generator, torch's random state and the run's
    evaluations so far (eval.csv rewritten: those made after the checkpoint are made again); its step."""
    trainer.load_state_dict(state["trainer"])
    generator.set_state(state["generator"])
    torch.set_rng_state(state["torch_rng"])
    run.state.evals[:] = state["evals"]
    run.state.step = state["step"]
    run.dir.write_evals(run.state.evals)
    return state["step"]


def check_checkpoint(state, path: Path, identity: dict, steps: int) -> None:
    """Refuse (RunRefused, one line) a checkpoint that is not a plas policy checkpoint or belongs to another
    run: other settings (their digest), seed, data or CVAE."""
    if not isinstance(state, dict) or any(k not in state for k in CHECKPOINT_KEYS):
        raise RunRefused(f"{path} is not a plas policy checkpoint (it lacks {', '.join(CHECKPOINT_KEYS)}); "
                         "not resumed: delete it to start the policy phase again, or use another "
                         "hydra.run.dir")
    theirs = state.get("run")
    if not isinstance(theirs, dict):
        raise RunRefused(f"{path} does not say which run it belongs to; not resumed: delete it to start the "
                         "policy phase again, or use another hydra.run.dir")
    differ = [f"{k} {theirs.get(k)!r} there, {v!r} here" for k, v in identity.items() if theirs.get(k) != v]
    if differ:
        raise RunRefused(f"{path} belongs to another run ({'; '.join(differ)}); not resumed into this "
                         "one: use another hydra.run.dir, or delete the checkpoint to start this run's "
                         "policy phase again")
    if not isinstance(state["step"], int) or not 0 <= state["step"] <= steps:
        raise RunRefused(f"{path} is at step {state['step']!r}, outside this run's 0..{steps} policy steps")


def check_cache_dir(cfg: Config, key: str) -> None:
    """The CVAE cache must take the run's CVAE, unless it already holds it (a read-only shared cache then
    serves): one line naming the setting before anything is written (also for a folder that cannot be made,
    plas.common.unwritable)."""
    cache = resolve_path(cfg.cvae_cache_dir)
    if (cache / f"cvae-{key}.pt").is_file():
        return
    problem = unwritable(cache)
    if problem:
        raise SettingError(f"setting 'cvae_cache_dir' ({cache}): {problem}, and it does not hold this run's "
                           "CVAE")


class Run:
    """One run into one directory (a single run, or one member of a batched one). on_eval(step, eval_row,
    evaluation_index), if given, sees each evaluation and may raise Pruned. group_dir: the directory of the
    sweep (or plas-batched's members) the run belongs to, which names its trackers' group. What is derived
    from the settings is derived here once: the device and its CUDA graphs, the settings digest, the CVAE
    key."""

    def __init__(self, cfg: Config, run_dir: Path, inputs: RunInputs, on_eval=None,
                 group_dir: Path | None = None, digest: str | None = None):
        self.cfg, self.inputs, self.on_eval, self.group_dir = cfg, inputs, on_eval, group_dir
        self.state = RunState()
        self.tracking = Tracking()  # the logger group's trackers, once the directory exists
        self.dir = RunDirectory(run_dir)
        try:
            self.device = resolve_device(cfg.device)
        except ValueError as e:  # (CUDA named where there is none)
            raise SettingError(str(e)) from None
        self.graphs = check_device_settings(cfg, self.device)
        use_device(self.device)
        self.start = time.time()
        self.digest = digest or settings_digest(cfg)  # (given by a caller that derived it already)
        d = inputs.data
        self.cvae_key = cvae_key(inputs.fingerprint, cfg, d.obs_dim, d.action_dim, inputs.max_action)
        # what a checkpoint must match to be resumed here (settings_digest leaves the seed out: it is beside
        # it)
        self.identity = {"settings_digest": self.digest, "seed": cfg.seed,
                         "data_fingerprint": inputs.fingerprint, "cvae_key": self.cvae_key}
        self.resume: tuple[dict, Path] | None = None  # the checkpoint to resume from (check)
        # a batched member's intact checkpoints, newest first (check(every_checkpoint=True)): the members
        # resume from the newest step they all have
        self.checkpoints: list[tuple[dict, Path]] = []
        self.provenance = provenance(self.device, now())
        self.baseline: dict | None = None  # the decoder's evaluation at z = 0, once the CVAE is there
        self.behaviour = behaviour_returns(inputs.dataset, inputs.files)
        self.written: dict | None = None  # the summary.json last written

    def check(self, resume: bool = True, every_checkpoint: bool = False) -> None:
        """Before anything is written: the CVAE cache can take the CVAE, the checkpoint to resume (intact,
        data only, this run's; every_checkpoint: a batched member's current and previous ones, for the step
        all members have) and the cache entries the CVAE phase would read (data only). Damaged files (and a
        `checkpoints` that is not a directory) are set aside with a line; an unsafe file or another run's
        checkpoint is refused (RunRefused / UnsafeFile, one line)."""
        check_cache_dir(self.cfg, self.cvae_key)
        folder = self.dir.path / CHECKPOINTS
        if folder.exists() and not folder.is_dir():
            aside = set_aside(folder)
            if aside is None:
                raise RunRefused(f"{folder} is not a directory (plas keeps the run's checkpoints there) and "
                                 "cannot be moved away: remove it, or give this run another hydra.run.dir")
            print(f"[plas] {folder}: not a directory; set aside (kept as {aside.name}): the policy phase "
                  "starts from step 0", flush=True)
        found = self.dir.intact_checkpoints(self.device, newest_only=not every_checkpoint) if resume else []
        for state, path in found:
            check_checkpoint(state, path, self.identity, self.cfg.policy.steps)
        self.checkpoints = found
        self.resume = found[0] if found else None
        check_cache_entries(self.cfg, self.cvae_key)

    def open(self) -> None:
        """Make the directory (its leftovers of killed writes removed) and open the trackers."""
        self.dir.create()
        self.tracking = Tracking.open(self.cfg, self.dir.path, self.digest, self.inputs.fingerprint,
                                      self.group_dir)

    def log_losses(self, phase: str):
        """The loop's on_log for this run: floats, the divergence check, a train_log.jsonl row."""
        def on_log(step: int, metrics: dict[str, torch.Tensor]) -> str:
            values = to_floats(metrics)
            check_finite(phase, step, values)
            self.log(phase, step, values)
            return f"loss={next(iter(values.values())):.4g}"
        return on_log

    def log(self, phase: str, step: int, values: dict[str, float]) -> None:
        self.dir.log({"phase": phase, "step": step, **values})
        self.tracking.log_train(phase, step, values)

    def summary(self) -> dict:
        """Write summary.json (docs/OUTPUTS.md) from the run's state and return it."""
        cfg, st, k = self.cfg, self.state, self.cfg.eval.last_k
        last = st.evals[-1] if st.evals else None
        norm = [e["normalized_score"] for e in st.evals[-k:] if e["normalized_score"] is not None]
        rets = [e["return_mean"] for e in st.evals[-k:]]
        running = st.status == "running"
        out = {
            "settings_digest": self.digest, "data_fingerprint": self.inputs.fingerprint,
            "dataset": cfg.dataset.name, "env_id": cfg.dataset.env_id, "seed": cfg.seed,
            "max_latent_action": cfg.policy.max_latent_action,
            "epsilon": cfg.perturbation.epsilon, "status": st.status,
            "final_return": last["return_mean"] if last else None,
            "final_normalized_score": last["normalized_score"] if last else None,
            "last_k": k, "last_k_return": float(np.mean(rets)) if rets else None,
            "last_k_normalized_score": float(np.mean(norm)) if norm else None,
            "cvae_reused": st.cvae_reused, "cvae_key": st.cvae_key, "policy_steps_done": st.step,
            "policy_steps": cfg.policy.steps, "cvae_steps": cfg.cvae.steps,
            # the width cvae.size_rule picked from the data's size (only where the rule is set)
            **({"cvae_hidden": list(cfg.cvae.hidden)} if getattr(cfg.cvae, "size_rule", None) else {}),
            "transitions": len(self.inputs.data), "dataset_files": self.inputs.files,
            "decoder_baseline": self.baseline, "data_behaviour": self.behaviour,
            "wall_seconds": round(time.time() - self.start, 3), "device": str(self.device), "error": st.error,
            "provenance": {**self.provenance, "ended_at": None if running else now()},
            # eval.csv is written before this summary and not after it: its digest makes a hand-edited row
            # visible
            "eval_csv_sha256": None if running else self.dir.evals_sha256(),
        }
        self.dir.write_summary(out)
        self.written = out
        if not running:
            self.tracking.finish(st.status, out)
        return out

    def close(self) -> dict:
        """The run's final summary, written where its state has changed since the last one."""
        if self.written is None or self.written["status"] != self.state.status:
            return self.summary()
        return self.written

    def end(self, e: BaseException) -> dict | None:
        """Record how the exception `e` ends the run (plas.train.outcome.ending) in its summary, if that can
        still be written (on a full disk or in a read-only directory, the error that stopped the run says
        so)."""
        st, how = self.state, ending(e)
        st.status, st.error = how.status, how.error
        if isinstance(e, Interrupted) and e.phase == "policy":
            st.step = e.resume_step or 0  # a resumed run starts from its last checkpoint
        elif how.status == "pruned":
            st.step = e.step
        if how.final:
            print(f"[plas] {e}", flush=True)
            return self.summary()
        try:
            return self.summary()
        except OSError:
            return None

    def cvae_phase(self, buffer: TensorBuffer) -> CVAE:
        self.state.phase = "cvae"
        cvae, self.state.cvae_reused = cvae_phase(self.cfg, self.cvae_key, self.inputs, buffer, self.device,
                                                  self.graphs["cvae"], self.log_losses("cvae"))
        self.state.cvae_key = self.cvae_key
        return cvae

    def evaluate_baseline(self, cvae: CVAE, evaluator: Evaluator | None) -> None:
        """The decoder at z = 0 with the policy's evaluation episodes (reused with a reused CVAE)."""
        if evaluator is None:
            return
        self.baseline = decoder_baseline(self.cfg, cvae, self.cvae_key, evaluator, self.inputs.normalize)
        self.dir.write_baseline(self.baseline)
        self.tracking.log_baseline(self.baseline)
        score = self.baseline["normalized_score"]
        print(f"[plas] decoder baseline (z = 0): return {self.baseline['return_mean']:.1f}"
              + (f" (normalised {score:.1f})" if score is not None else "")
              + (" (cached with the CVAE)" if self.baseline["reused"] else ""), flush=True)

    def evaluate(self, step: int, policy: LatentPolicy, evaluator: Evaluator) -> dict:
        """One evaluation: a row of eval.csv, the trackers, the run's evaluation hook."""
        row = evaluation_row(step, evaluator(policy), self.inputs, self.start)
        self.state.evals.append(row)
        self.dir.write_evals(self.state.evals)
        self.tracking.log_eval(step, row)
        if self.on_eval is not None:
            self.on_eval(step, row, len(self.state.evals))
        return row

    def finish(self, trainer: PolicyTrainer, generator: torch.Generator, store=lambda state: state) -> None:
        """The completed policy phase's files: the final checkpoint, the final weights and policy.pt."""
        steps = self.cfg.policy.steps
        self.dir.save_checkpoint(store(policy_checkpoint(trainer, steps, self.state.evals, generator,
                                                         self.identity)))
        self.dir.save_final_policy(store(trainer.policy.state_dict()))
        self.write_policy(trainer.policy)
        self.state.step, self.state.phase, self.state.status = steps, "done", "completed"

    def write_policy(self, policy: LatentPolicy) -> None:
        """policy.pt: the trained policy with what acting and evaluating it as this run did need
        (plas.policy)."""
        cfg, ds, evals = self.cfg, self.cfg.dataset, self.state.evals
        save_policy(self.dir.policy_path, policy, env_id=ds.env_id, max_episode_steps=ds.max_episode_steps,
                    dataset=ds.name, seed=cfg.seed, eval_episodes=cfg.eval.episodes,
                    reference_returns=list(self.inputs.ref or []) or None, settings_digest=self.digest,
                    data_fingerprint=self.inputs.fingerprint, cvae_key=self.cvae_key,
                    provenance=self.provenance, policy_steps=cfg.policy.steps,
                    final_evaluation=evals[-1] if evals else None)


# ---- the policy phase: one run's trainer, or K members' batched trainer
# --------------------------------------
class SinglePolicy:
    """One run's policy phase, with its own trainer (plas.algo: the implementation `policy.impl` names),
    resumed from its checkpoint, checkpointed, evaluated (its evaluation hook may prune it)."""

    def __init__(self, run: Run, trainers: list[PolicyTrainer], buffer: TensorBuffer, evaluators: list):
        self.run, self.trainer, self.buffer, self.evaluator = run, trainers[0], buffer, evaluators[0]

    def train(self) -> None:
        run, trainer, buffer, cfg = self.run, self.trainer, self.buffer, self.run.cfg
        step, steps, evals = 0, cfg.policy.steps, run.state.evals
        if run.resume is not None:
            (state, path), run.resume = run.resume, None
            step = restore_checkpoint(state, run, trainer, buffer.generator)
            print(f"[plas] policy phase: resuming from step {step} ({path})", flush=True)
        run.dir.truncate_log("policy", step)  # (also without a checkpoint: a killed first attempt's rows go)

        def save(s: int) -> None:
            run.dir.save_checkpoint(policy_checkpoint(trainer, s, evals, buffer.generator, run.identity))

        def on_step(s: int) -> str | None:
            if self.evaluator is None or (s % cfg.eval.every != 0 and s != steps):
                return None
            row = run.evaluate(s, trainer.policy, self.evaluator)
            score = row["normalized_score"]
            return f"eval={row['return_mean']:.1f}" + (f" ({score:.1f})" if score is not None else "")

        batch_size = cfg.policy.batch_size
        update = step_function(lambda: trainer.update(buffer.sample(batch_size)), run.graphs["policy"],
                               "policy", [buffer.generator])
        train_loop("policy", update, steps=steps, start_step=step, log_every=cfg.log.every,
                   checkpoint_every=cfg.checkpoint.every, on_log=run.log_losses("policy"), save=save,
                   on_step=on_step, tensors=trainer.named_tensors)
        run.finish(trainer, buffer.generator)


def common_checkpoint(runs: list[Run]) -> tuple[int, list[tuple[dict, Path]] | None]:
    """The newest policy step at which every member has an intact checkpoint of its own, with each member's
    (state, path) there; (0, None) when there is none. (Members checkpoint one after another: a process
    killed between two of them leaves some at the new step and the rest at the one before, which all of
    them still have as their previous checkpoint.)"""
    by_step = [{state["step"]: (state, path) for state, path in r.checkpoints} for r in runs]
    common = set(by_step[0]).intersection(*by_step[1:]) - {0}
    if not common:
        if any(by_step):
            found = "; ".join(f"member {k}: {sorted(b) or 'none'}" for k, b in enumerate(by_step))
            print(f"[plas] the members' checkpoints have no step in common ({found}): the batched policy "
                  "phase starts from step 0", flush=True)
        return 0, None
    step = max(common)
    return step, [b[step] for b in by_step]


class BatchedPolicy:
    """K members' policy phases as one batched model (plas.algo.fast.batched): each member its own batches
    (its generator), logging, divergence checks, evaluations and checkpoints (each member's the one its own
    run would write; an interrupted batched phase resumes from the newest step every member has); a member
    that diverges stops counting and the others go on."""

    def __init__(self, runs: list[Run], trainers: list[PolicyTrainer], generators: list[torch.Generator],
                 buffer: TensorBuffer, evaluators: list):
        self.runs, self.trainers, self.generators, self.buffer = runs, trainers, generators, buffer
        self.evaluators = evaluators
        self.start_step, found = common_checkpoint(runs)
        for r in runs:
            r.checkpoints = []  # (the states are loaded below or not at all: their memory goes)
        if found is not None:  # the members' own states, before they are stacked
            for trainer, generator, run, (state, _) in zip(trainers, generators, runs, found, strict=True):
                restore_checkpoint(state, run, trainer, generator)  # (torch's state: one process's, in each)
        self.batched = BatchedPolicyTrainer(trainers)

    def train(self) -> None:
        runs, batched, c0 = self.runs, self.batched, self.runs[0].cfg
        steps, start = c0.policy.steps, self.start_step
        print(f"[plas] batched policy phase: {len(runs)} members, {steps} steps, "
              f"{'one shared' if batched.shared_decoder else 'stacked'} decoder"
              + (f"; resuming from step {start} (the members' checkpoints)" if start else ""), flush=True)
        for run in runs:
            run.dir.truncate_log("policy", start)  # a killed attempt's rows after the checkpoint go

        def running() -> list[tuple[int, Run]]:
            return [(k, r) for k, r in enumerate(runs) if r.state.status == "running"]

        def on_log(step: int, metrics: dict[str, torch.Tensor]) -> str:
            # (metrics, K): one host sync for all members
            table = torch.stack(list(metrics.values())).tolist()
            for k, run in running():
                values = {key: row[k] for key, row in zip(metrics, table, strict=True)}
                try:
                    check_finite("policy", step, values)
                    check_tensors("policy", step, batched.member_tensors(k),
                                  {key: v[k] for key, v in metrics.items()})
                except Diverged as e:  # this member stops counting; the others go on
                    run.state.status, run.state.error = "diverged", str(e)
                    print(f"[plas] member {k}: {e}", flush=True)
                    continue
                run.log("policy", step, values)
            return f"members running={len(running())}"

        def on_step(step: int) -> str | None:
            if step % c0.eval.every != 0 and step != steps:
                return None
            for k, run in running():
                run.state.step = step
                if self.evaluators[k] is not None:
                    run.evaluate(step, self.trainers[k].policy, self.evaluators[k])
            return f"evaluated at {step}"

        batch_size = c0.policy.batch_size
        def step() -> dict:
            return batched.update(self.buffer.sample_members(self.generators, batch_size))

        def save(s: int) -> None:  # each running member's checkpoint, as its own run would write it
            batched.sync_optimizers()
            for k, run in running():
                run.dir.save_checkpoint(own_storage(policy_checkpoint(self.trainers[k], s, run.state.evals,
                                                                      self.generators[k], run.identity)))

        update = step_function(step, runs[0].graphs["policy"], "policy", self.generators)
        train_loop("policy", update, steps=steps, start_step=start, log_every=c0.log.every,
                   checkpoint_every=c0.checkpoint.every, on_log=on_log, on_step=on_step, save=save)
        batched.sync_optimizers()
        for k, run in running():
            run.finish(self.trainers[k], self.generators[k], store=own_storage)


def train(runs: list[Run], inputs: RunInputs, batched: bool = False) -> list[dict]:
    """The pipeline, for one run or (batched) K members (directories open, checks done): each run's summary.
    One run trains with its own trainer; K members (plas-batched, also K = 1) with one batched trainer,
    computing exactly what K separate runs would (same initialisation, same batches, same updates up to
    floating-point order)."""
    first, d = runs[0], inputs.data
    set_seed(first.cfg.seed)
    for r in runs:
        r.summary()
    evaluators: list[Evaluator | None] = []
    try:
        buffer = TensorBuffer.from_transitions(d, device=first.device, seed=first.cfg.seed)
        print(f"[plas] dataset {first.cfg.dataset.name}: {len(buffer)} transitions from "
              f"{', '.join(inputs.files)} on {first.device}", flush=True)
        evaluators = [make_evaluator(r.cfg, inputs, r.device) for r in runs]
        cvaes: dict[str, CVAE] = {}
        trainers, generators = [], []
        for r, evaluator in zip(runs, evaluators, strict=True):
            seed = r.cfg.seed
            set_seed(seed)
            buffer.generator.manual_seed(seed)
            # (members of one CVAE share it in memory)
            cvae = cvaes.setdefault(r.cvae_key, r.cvae_phase(buffer))
            r.evaluate_baseline(cvae, evaluator)
            set_seed(seed + 1)  # the policy phase's randomness does not depend on the CVAE's origin
            r.state.phase = "policy"
            if not batched:
                buffer.generator.manual_seed(seed + 1)
                trainers.append(make_policy_trainer(cvae, d.obs_dim, d.action_dim, r.cfg.policy,
                                                    r.cfg.perturbation))
            else:
                trainers.append(FastPolicyTrainer(cvae, d.obs_dim, d.action_dim, r.cfg.policy,
                                                  r.cfg.perturbation))
                generators.append(torch.Generator(device=r.device).manual_seed(seed + 1))
        phase = (BatchedPolicy(runs, trainers, generators, buffer, evaluators) if batched
                 else SinglePolicy(first, trainers, buffer, evaluators))
        phase.train()
    except BaseException as e:
        for r in runs:
            if r.state.status == "running":
                r.end(e)
        if not ending(e).final:
            raise
    finally:  # trials may run one after another in one process: free the envs
        for evaluator in evaluators:
            if evaluator is not None:
                evaluator.close()
    return [r.close() for r in runs]


def run(cfg: DictConfig | Config, run_dir: Path, on_eval=None, group_dir: Path | None = None) -> dict:
    """Validate and load (raising SettingError / DatasetError / RunRefused before anything is written), then
    train, holding the run directory (RunBusy if another process has it). on_eval(step, eval_row,
    evaluation_index), if given, sees each evaluation and may raise Pruned; group_dir: the sweep directory of
    a multirun's job."""
    cfg = typed(cfg)
    digest = settings_digest(cfg)
    done = completed(run_dir, cfg, say=True, digest=digest)
    if done is None:
        with RunDirectory(run_dir).held():
            done = completed(run_dir, cfg, digest=digest)  # (another process may have completed it meanwhile)
            if done is None:
                inputs = RunInputs(cfg)
                job = Run(inputs.sized(cfg), run_dir, inputs, on_eval, group_dir, digest)
                job.check()
                if cfg.flush_denormals:
                    flush_denormals(True)  # process-wide; see plas.utils.flush_denormals
                job.open()
                return train([job], inputs)[0]
    print(f"[plas] {run_dir} already completed; skipping (delete summary.json to run it again)", flush=True)
    return done
