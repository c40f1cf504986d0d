"""A sweep's jobs as `plas-batched` processes (`plas-sweep batched NAME`): the jobs that differ only in seed,
max latent action or epsilon (all zero or all positive) become the members of one process, which trains their
policies as one batched model on one device (plas.train.batched); e.g. Figure 6: one process per dataset, 12
members (4 max latent actions x 3 seeds)."""

from __future__ import annotations

from collections import defaultdict

from plas.sweeps.grid import expand_sweep, resolve_jobs

# the sweep axes a member may differ in (group options and their settings), and the member setting of each
AXES = {"seed": "seed", "max_latent_action": "policy.max_latent_action",
        "policy.max_latent_action": "policy.max_latent_action", "perturbation": "perturbation.epsilon",
        "perturbation.epsilon": "perturbation.epsilon"}
MEMBER_VALUE = {"seed": "seed", "policy.max_latent_action": "max_latent_action",
                "perturbation.epsilon": "epsilon"}


def _key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def batched_commands(name: str, overrides: list[str] = (), out: str | None = None) -> list[list[str]]:
    """One `plas-batched` argument list per group of jobs of `plas -m +sweep=NAME OVERRIDES` that can run as
    members of one process; member k of group G writes OUT/G/k (default OUT: outputs/batched/NAME)."""
    jobs = expand_sweep(name, list(overrides))
    resolved = resolve_jobs(name, jobs)
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for job, r in zip(jobs, resolved, strict=True):
        shared = tuple(o for o in job if _key(o) not in AXES)
        groups[(shared, r["epsilon"] > 0)].append(r)
    per_dataset: dict[str, int] = defaultdict(int)
    for members in groups.values():
        per_dataset[members[0]["dataset"]] += 1
    root = out or f"outputs/batched/{name}"
    commands, used = [], set()
    for (shared, perturbed), members in groups.items():
        label = members[0]["dataset"]
        if per_dataset[label] > 1:
            label += "-latent+p" if perturbed else "-latent"
        while label in used:
            label += "+"
        used.add(label)
        args = []
        for setting, field in MEMBER_VALUE.items():
            values = [m[field] for m in members]
            if setting == "seed" or len(set(values)) > 1:
                args += ["--members", f"{setting}=" + ",".join(str(v) for v in values)]
        commands.append(["plas-batched", *args, "--out", f"{root}/{label}", *shared])
    return commands
