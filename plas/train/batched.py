"""Several PLAS runs trained in one process as one batched model (e.g. Figure 6's four max latent actions on
one CVAE, or several seeds), each member written as an ordinary run directory (docs/OUTPUTS.md).

    plas-batched --members policy.max_latent_action=0.5,1,2,3 --out outputs/batched/fig6 dataset=hopper-medium

Every member runs exactly the computation of a separate `plas` run (same initialisation, same batches, same
updates up to floating-point order; `plas.algo.fast.batched`). Members may differ in `seed`,
`policy.max_latent_action` and `perturbation.epsilon` (all zero or all positive); everything else must agree.
The members go through the same pipeline as a single run (`plas.train.runner.train`, its K-member case): the
same order, the same loop (`plas.train.loop`), with per-member logging, divergence checks and evaluations.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

# (VARYING: the settings plas-batched members may differ in)
from plas.config import VARYING, Config, compose, settings_digest
from plas.train.console import console_log
from plas.train.prepare import RunInputs, typed
from plas.train.run_dir import CONSOLE
from plas.train.runner import Run, train
from plas.utils import flush_denormals


def member_overrides(spec: list[str]) -> list[list[str]]:
    """['seed=0,1', 'policy.max_latent_action=1,2'] -> zipped member overrides (lists of equal length, or
    1)."""
    keys, values = [], []
    for item in spec:
        key, sep, vals = item.partition("=")
        if not sep or not vals:
            raise SystemExit(f"plas-batched: error: --members expects key=v1,v2,..., got '{item}'")
        if key not in VARYING:
            raise SystemExit(f"plas-batched: error: members may differ only in {', '.join(VARYING)}, "
                             f"not '{key}'")
        keys.append(key)
        values.append(vals.split(","))
    n = max(len(v) for v in values)
    for key, v in zip(keys, values, strict=True):
        if len(v) not in (1, n):
            raise SystemExit(f"plas-batched: error: --members {key} has {len(v)} values, others have {n}")
    return [[f"{key}={v[i if len(v) > 1 else 0]}" for key, v in zip(keys, values, strict=True)]
            for i in range(n)]


def check_members(cfgs: list[Config]) -> None:
    def strip(cfg):
        c = OmegaConf.to_container(OmegaConf.structured(cfg))
        c.pop("seed")
        c["policy"].pop("max_latent_action")
        eps = c["perturbation"].pop("epsilon")
        c["perturbation"]["enabled"] = eps > 0
        c.pop("hydra", None)
        return c

    base = strip(cfgs[0])
    for i, cfg in enumerate(cfgs[1:], 1):
        other = strip(cfg)
        if other != base:
            diff = sorted(k for k in set(base) | set(other) if base.get(k) != other.get(k))
            raise SystemExit(f"plas-batched: error: member {i} differs from member 0 in {', '.join(diff)} "
                             f"(members may differ only in {', '.join(VARYING)}; epsilon all 0 or all > 0)")
    # Two members of one seed, max latent action and epsilon are one run trained twice (the same numbers
    # twice,
    # counted as two seeds nowhere, but costing a member's time): refused.
    seen: dict[tuple, int] = {}
    for i, cfg in enumerate(cfgs):
        same = seen.setdefault((cfg.seed, cfg.policy.max_latent_action, cfg.perturbation.epsilon), i)
        if same != i:
            raise SystemExit(f"plas-batched: error: members {same} and {i} are the same run (seed "
                             f"{cfg.seed}, max latent action {cfg.policy.max_latent_action}, epsilon "
                             f"{cfg.perturbation.epsilon})")


def compose_members(overrides: list[str], member_spec: list[str]) -> tuple[list[DictConfig], list[list[str]]]:
    """Each member's composed config (the shared overrides plus its own; plas-batched saves it as the member's
    .hydra/config.yaml) and its own overrides. SettingError for an invalid one."""
    members = member_overrides(member_spec)
    cfgs = [compose(overrides + m) for m in members]
    check_members([typed(c) for c in cfgs])
    return cfgs, members


def run_batched(cfgs: list[DictConfig | Config], run_dirs: list[Path],
                overrides: list[list[str]] | None = None,
                watch: Callable[[list[Run]], None] | None = None) -> list[dict]:
    """Train the members together; member k's directory gets the files of an ordinary run (an interrupted
    batched policy phase resumes from the newest checkpoint step every member has; the CVAE phase resumes or
    is reused through the cache). A
    composed config is saved as the member's .hydra/config.yaml as it is (its interpolations unresolved).
    watch(runs), if given, sees the members' Runs before anything is written (an Optuna trial of K seeds sets
    their on_eval there: plas.sweeps.search.MemberReports)."""
    settings = [typed(c) for c in cfgs]
    inputs = RunInputs(settings[0])  # validates member 0; the others differ only in seed / mla / epsilon
    runs = [Run(inputs.sized(s), Path(d), inputs, group_dir=Path(d).parent, digest=settings_digest(s))
            for s, d in zip(settings, run_dirs, strict=True)]
    if watch is not None:
        watch(runs)
    for r in runs:  # before any directory is made
        r.check(every_checkpoint=True)
    if settings[0].flush_denormals:
        flush_denormals(True)  # process-wide; see plas.utils.flush_denormals
    for k, (cfg, r) in enumerate(zip(cfgs, runs, strict=True)):
        record = r.dir.path / ".hydra"
        record.mkdir(parents=True, exist_ok=True)
        saved = cfg if isinstance(cfg, DictConfig) else OmegaConf.structured(cfg)
        OmegaConf.save(saved, record / "config.yaml", resolve=False)
        OmegaConf.save(OmegaConf.create(overrides[k] if overrides else []), record / "overrides.yaml")
        r.open()  # the members are one group (--out)
    with console_log([r.dir.path / CONSOLE for r in runs]):  # the one process's output, in every member's dir
        return train(runs, inputs, batched=True)
