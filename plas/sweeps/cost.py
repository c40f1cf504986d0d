"""What CVAE sharing saves on a sweep (`plas-sweep cost`): the jobs' and distinct CVAEs' gradient steps,
priced by steps/s of each network shape measured here."""

from __future__ import annotations

import torch

from plas.algo import make_cvae_trainer, make_policy_trainer
from plas.algo.networks import CVAE
from plas.config import CVAEConfig, PerturbationConfig, PolicyConfig
from plas.sweeps.grid import expand_sweep, resolve_jobs
from plas.train.speed import ACTION_DIM, STATE_DIM, round_robin, synthetic_buffer, timed


def compute_cost(name: str, overrides: list[str] = (), steps: int = 100, repeats: int = 3) -> dict:
    """What CVAE sharing saves on a sweep: the jobs' and distinct CVAEs' gradient steps (from the composed
    configs), priced by steps/s of each network shape measured here at its batch size (plas.train.speed's
    synthetic Hopper-sized data, round-robin so that all shapes see the same machine load). Evaluation is not
    priced."""
    jobs = resolve_jobs(name, expand_sweep(name, overrides))
    cvae_of = lambda j: (j["dataset"], j["seed"], tuple(j["cvae_hidden"]), j["cvae_steps"], j["cvae_batch"])  # noqa: E731
    distinct = {cvae_of(j): j for j in jobs}
    shapes_c = {(tuple(j["cvae_hidden"]), j["cvae_batch"]) for j in jobs}
    shapes_p = {(tuple(j["cvae_hidden"]), tuple(j["policy_hidden"]), j["epsilon"] > 0, j["policy_batch"])
                for j in jobs}
    device = torch.device("cpu")
    buffer = synthetic_buffer(device)
    candidates = {}
    for hidden, batch in shapes_c:
        t = make_cvae_trainer(CVAE(STATE_DIM, ACTION_DIM, 2 * ACTION_DIM, hidden, 1.0), CVAEConfig())
        candidates[("cvae", hidden, batch)] = lambda n, t=t, b=batch: timed(t.update, buffer, b, n)
    for ch, ph, perturbed, batch in shapes_p:
        cvae = CVAE(STATE_DIM, ACTION_DIM, 2 * ACTION_DIM, ch, 1.0)
        t = make_policy_trainer(cvae, STATE_DIM, ACTION_DIM, PolicyConfig(hidden=list(ph)),
                                PerturbationConfig(epsilon=0.05 if perturbed else 0.0, hidden=list(ph)))
        candidates[("policy", ch, perturbed, batch)] = lambda n, t=t, b=batch: timed(t.update, buffer, b, n)
    rates = {k: sorted(v)[len(v) // 2] for k, v in round_robin(candidates, steps, repeats).items()}
    cvae_s = lambda j: j["cvae_steps"] / rates[("cvae", tuple(j["cvae_hidden"]), j["cvae_batch"])]  # noqa: E731
    policy_s = sum(j["policy_steps"] / rates[("policy", tuple(j["cvae_hidden"]), j["epsilon"] > 0,
                                               j["policy_batch"])] for j in jobs)
    shared, unshared = sum(cvae_s(j) for j in distinct.values()), sum(cvae_s(j) for j in jobs)
    return {"jobs": len(jobs), "cvae_trainings_shared": len(distinct), "cvae_trainings_unshared": len(jobs),
            "rates_steps_per_s": {" ".join(map(str, k)): round(v, 1) for k, v in rates.items()},
            "cvae_hours_shared": shared / 3600, "cvae_hours_unshared": unshared / 3600,
            "policy_hours": policy_s / 3600, "threads": torch.get_num_threads(),
            "saved_fraction": (unshared - shared) / (unshared + policy_s)}
