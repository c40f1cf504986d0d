"""What a sweep in sweeps/ would run: its jobs as Hydra's basic sweeper expands them, each job's settings, and
the directory tree they go to."""

from __future__ import annotations

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser

from plas.config import compose, config_context, sweep_axes


# ---- listing -----------------------------------------------------------------------------------------
def expand_sweep(name: str, overrides: list[str] = ()) -> list[list[str]]:
    """The jobs `plas -m +sweep=NAME OVERRIDES` would launch (each a list of overrides), as Hydra's basic
    sweeper expands them: the sweep file's hydra.sweeper.params, the command line winning for the same key."""
    cfg = compose([f"+sweep={name}"], return_hydra_config=True)
    params = [f"{k}={v}" for k, v in (cfg.hydra.sweeper.get("params") or {}).items()]
    parsed = OverridesParser.create().parse_overrides(params + list(overrides))
    return [job + [f"+sweep={name}"] for job in BasicSweeper.split_arguments(parsed, None)[0]]


def resolve_jobs(name: str, jobs: list[list[str]]) -> list[dict]:
    """Each job's settings as its composed config resolves them (dataset files set their own defaults)."""
    out = []
    with config_context():  # one initialisation for all the jobs
        for job in jobs:
            c = compose(job)
            out.append({"overrides": job, "dataset": str(c.dataset.name), "seed": int(c.seed),
                            "max_latent_action": float(c.policy.max_latent_action),
                            "epsilon": float(c.perturbation.epsilon), "cvae_hidden": list(c.cvae.hidden),
                            "cvae_steps": int(c.cvae.steps), "cvae_batch": int(c.cvae.batch_size),
                            "policy_hidden": list(c.policy.hidden), "policy_steps": int(c.policy.steps),
                            "policy_batch": int(c.policy.batch_size),
                            "perturbation_hidden": list(c.perturbation.hidden)})
    return out


def sweep_tree(name: str, overrides: list[str] = ()) -> str:
    """The directory `plas -m +sweep=NAME OVERRIDES` writes to (hydra.sweep.dir), its settings digest
    included: the sweep composed with its fixed overrides (what Hydra composes before it launches the
    jobs)."""
    _, fixed = sweep_axes({}, overrides)
    return str(compose([f"+sweep={name}", *fixed], return_hydra_config=True).hydra.sweep.dir)
