"""The settings, in one place: the typed schema of every key of a run and every check of a setting (composing
the config tree outside an app, the settings digest and a sweep's identity are plas.config_tree's,
re-exported here).

The schema is the dataclasses below, registered in Hydra's ConfigStore as `plas_schema`, the first entry of
conf/config.yaml's defaults list: their defaults are the defaults, written only here (conf/ holds the values
that differ; tests/test_defaults_once.py), each field carries its doc line and its rule (`setting(default,
doc, rule)`), and the types are OmegaConf's to check: Hydra refuses, while composing, any key a config file
sets that the schema lacks and any value of the wrong type. Written by hand are PLAS's own rules only:
`check_overrides` refuses a command line's malformed override, unknown key (also with `+`, which Hydra would
add silently), unknown group option, value not written as its type or out of range before Hydra composes
anything; `validate` checks a composed config (each field's rule, the values interpolations give, the few
rules that tie two keys) before anything is trained or written. Every refusal is a SettingError of one line
that names the key, with the key that was meant for a near miss.

    python -m plas.config      # every setting: key, type, default and what it does
"""

from __future__ import annotations

import difflib
import importlib.util
import math
import re
import types
import typing
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Union

from hydra.core.config_store import ConfigStore
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override
from hydra.errors import OverrideParseException
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf
from omegaconf.errors import (
    ConfigAttributeError,
    ConfigKeyError,
    InterpolationResolutionError,
    InterpolationToMissingValueError,
    OmegaConfBaseException,
    ValidationError,
)

from plas.common import resolve_path
from plas.config_tree import CONFIG_DIR, _hydra_ready, listing_groups_once
from plas.config_tree import NOT_IN_DIGEST as NOT_IN_DIGEST
from plas.config_tree import SWEEP_DIGEST as SWEEP_DIGEST
from plas.config_tree import compose as compose
from plas.config_tree import config_context as config_context
from plas.config_tree import settings_digest as settings_digest
from plas.config_tree import sweep_axes as sweep_axes
from plas.config_tree import sweep_digest as sweep_digest

SCHEMA_NAME = "plas_schema"  # the ConfigStore entry conf/config.yaml starts from


class SettingError(ValueError):
    """An invalid setting; the message names the key."""


# ---- rules: what a value must satisfy; a field's rule is in its metadata -----------------------------------
@dataclass(frozen=True)
class Rule:
    """`ok(value)`, else the refusal "setting 'KEY' {says}, got VALUE" (without the value where `show` is
    False). A rule sees only values of the field's type (None only where the field is Optional)."""

    ok: Callable[[Any], bool]
    says: str
    show: bool = True


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def one_of(*choices: str) -> Rule:
    return Rule(lambda v: v in choices, f"must be {', '.join(choices[:-1])} or {choices[-1]}")


POSITIVE = Rule(lambda v: v > 0, "must be > 0")
NON_NEGATIVE = Rule(lambda v: v >= 0, "must be >= 0")
AT_LEAST_ONE = Rule(lambda v: v >= 1, "must be >= 1")
UNIT = Rule(lambda v: 0 <= v <= 1, "must be in [0, 1]")
RATE = Rule(lambda v: 0 < v <= 1, "must be in (0, 1]")
LAYERS = Rule(lambda v: len(v) >= 1 and all(_is_int(h) and h > 0 for h in v),
              "must be a non-empty list of positive integers")
NON_EMPTY = Rule(bool, "is empty", show=False)
# the dataset's name is a folder of the default run directory (outputs/runs/<name>/...): one folder, not a
# path
FOLDER_NAME = Rule(lambda v: bool(v) and v not in (".", "..") and not set(v) & set("/\\\0") and len(v) <= 200,
                   "must be one folder name (1-200 characters, no '/' or '\\', not '.' or '..')")
PRECISION = one_of("fp32", "bf16", "tf32")
IMPL = one_of("fast", "reference")
PRECISION_DOC = ("fp32 | bf16 (opt-in bf16 matmuls; fp32 weights, optimiser states and losses; "
                 "BENCHMARKS.md) | tf32 (CUDA only: float32 matmuls in TensorFloat-32)")
CUDA_GRAPH = Rule(lambda v: v.lower() in ("auto", "true", "false"), "must be auto, true or false")
CUDA_GRAPH_DOC = ("auto | true | false: capture the whole step (batch draw, update, Adam, targets) in a CUDA "
                  "graph and replay it (auto = on where the run uses CUDA and impl is fast; "
                  "plas.algo.fast.graphs)")
IMPL_DOC = "fast (hand-written forward/backward, plas.algo.fast) | reference (the readable plas.algo.plas)"
DEVICE = Rule(lambda v: v in ("auto", "cpu", "cuda") or v.startswith("cuda:"), "must be auto, cpu or cuda")
# numpy seeds from [0, 2**32 - 1], and a run seeds its policy phase with seed + 1
SEED_MAX = 2**32 - 2
SEED = Rule(lambda v: 0 <= v <= SEED_MAX, f"must be in [0, {SEED_MAX}] (numpy's seed range; the policy phase "
                                          "seeds with seed + 1)")


def setting(default: Any = MISSING, doc: str = "", rule: Rule | None = None, *,
            factory: Callable[[], Any] | None = None, items: type | None = None) -> Any:
    """A schema field: its default (`factory` for a list or a group of settings; MISSING = a config file must
    set it), its doc line, its rule, and for a list of groups of settings the dataclass of each item."""
    meta = {"doc": doc, "rule": rule, "items": items}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


# ---- the schema --------------------------------------------------------------------------------------------
@dataclass
class CVAEConfig:
    """Phase 1: the conditional VAE of the behaviour policy."""

    hidden: list[int] = setting(
        factory=lambda: [750, 750], rule=LAYERS,
        doc="hidden layer sizes of the encoder and of the decoder (the network group: paper = this default)")
    size_rule: str | None = setting(
        None, "null: cvae.hidden as set; `appendix`: the appendix's rule from the data's size instead, "
              "(750, 750) for 1e6 transitions or more, (128, 128) below (network=by-size)",
        Rule(lambda v: v in (None, "appendix"), "must be null or appendix"))
    lr: float = setting(1e-4, "Adam learning rate", POSITIVE)
    steps: int = setting(500_000, "gradient steps", NON_NEGATIVE)
    batch_size: int = setting(100, "transitions per gradient step", AT_LEAST_ONE)
    kl_weight: float = setting(0.5, "weight of KL(q(z | s, a) || N(0, I)) against the reconstruction MSE",
                               NON_NEGATIVE)
    latent_dim: int | None = setting(
        None, "latent size; null = 2 x the action size (the BCQ/PLAS choice)",
        Rule(lambda v: v is None or v >= 1, "must be null or a positive integer"))
    precision: str = setting("fp32", PRECISION_DOC, PRECISION)
    impl: str = setting("fast", IMPL_DOC, IMPL)
    cuda_graph: str = setting("auto", CUDA_GRAPH_DOC, CUDA_GRAPH)


@dataclass
class PolicyConfig:
    """Phase 2: the latent actor and the twin critics."""

    hidden: list[int] = setting(
        factory=lambda: [400, 300], rule=LAYERS,
        doc="hidden layer sizes of the actor and of each critic (the network group: paper = this default)")
    actor_lr: float = setting(1e-4, "Adam learning rate of the actor (and the perturbation layer)", POSITIVE)
    critic_lr: float = setting(1e-3, "Adam learning rate of the critics", POSITIVE)
    steps: int = setting(500_000, "gradient steps", NON_NEGATIVE)
    batch_size: int = setting(100, "transitions per gradient step", AT_LEAST_ONE)
    tau: float = setting(0.005, "Polyak rate of the target networks", RATE)
    lmbda: float = setting(
        1.0, "weight of min(Q1', Q2') against max in the critic target; 1 = clipped double Q (the paper's "
             "MuJoCo runs)", UNIT)
    discount: float = setting(0.99, "discount factor", UNIT)
    max_latent_action: float = setting(
        2.0, "bound of the latent action: z = max_latent_action * tanh(MLP(s)) (the max_latent_action group: "
             "mla2 = this default)", POSITIVE)
    precision: str = setting("fp32", PRECISION_DOC, PRECISION)
    impl: str = setting("fast", IMPL_DOC, IMPL)
    cuda_graph: str = setting("auto", CUDA_GRAPH_DOC, CUDA_GRAPH)


@dataclass
class PerturbationConfig:
    """The optional perturbation layer (Latent+P): xi = epsilon * tanh(MLP(s, a))."""

    epsilon: float = setting(0.0, "bound of the perturbation; 0 = no perturbation layer (Latent) (the "
                                  "perturbation group: eps0 = this default)",
                             Rule(lambda v: v >= 0, "must be >= 0 (0 disables the perturbation layer)"))
    hidden: list[int] = setting(factory=lambda: [400, 300], rule=LAYERS,
                                doc="hidden layer sizes (the network group: paper = this default)")


@dataclass
class EvalConfig:
    """Evaluations of the policy in the dataset's env (none without dataset.env_id)."""

    every: int = setting(5000, "policy steps between evaluations", AT_LEAST_ONE)
    episodes: int = setting(10, "episodes per evaluation; 0 = no evaluation", NON_NEGATIVE)
    last_k: int = setting(10, "the summary also reports the mean of the last k evaluations", AT_LEAST_ONE)


@dataclass
class LogConfig:
    """The training log."""

    every: int = setting(1000, "steps between training-log rows (losses) and divergence checks", AT_LEAST_ONE)


@dataclass
class CheckpointConfig:
    """Checkpoints, to resume an interrupted run."""

    every: int = setting(50_000, "policy steps between checkpoints", AT_LEAST_ONE)


@dataclass
class TensorBoardConfig:
    """TensorBoard event files, written with torch.utils.tensorboard's SummaryWriter."""

    enabled: bool = setting(False, "write TensorBoard event files (logger=tensorboard sets it)")
    dir: str | None = setting(None, "null = tensorboard/ in the run directory; a directory = every run's "
                                    "event files under DIR/<group>/<run name>")


@dataclass
class MLflowConfig:
    """An MLflow run per plas run, through MLflow's tracking client."""

    enabled: bool = setting(False, "log to MLflow (logger=mlflow sets it)")
    tracking_uri: str | None = setting(
        None, "any MLflow tracking URI (sqlite:///mlflow.db, http://host:5000, file:/dir); null = the file "
              "store mlruns/ in the group's directory (a sweep's, plas-batched's --out), else in the run "
              "directory")
    experiment: str | None = setting(None, "the MLflow experiment; null = the group's name, else 'plas'")


@dataclass
class WandbConfig:
    """A Weights & Biases run per plas run."""

    enabled: bool = setting(False, "log to W&B (logger=wandb sets it)")
    mode: str = setting("offline", "offline (files only; `wandb sync DIR` uploads them later) | online | "
                                   "shared | disabled", one_of("offline", "online", "shared", "disabled"))
    project: str = setting("plas", "the W&B project", NON_EMPTY)
    entity: str | None = setting(None, "the W&B entity (user or team); null = W&B's default")
    dir: str | None = setting(None, "where W&B's files go (a wandb/ folder in it); null = the run directory")


@dataclass
class LoggerConfig:
    """Experiment tracking beside the run directory's own files (always written): the logger group,
    conf/logger/ (csv = those files only; tensorboard, mlflow, wandb add a tracker; logger=[a,b] both)."""

    group: str | None = setting(None, "the runs' group (MLflow experiment, W&B group); null = the sweep "
                                      "directory's name in a multirun, plas-batched's --out name, else none")
    tensorboard: TensorBoardConfig = setting(factory=TensorBoardConfig, doc="TensorBoard event files")
    mlflow: MLflowConfig = setting(factory=MLflowConfig, doc="MLflow tracking")
    wandb: WandbConfig = setting(factory=WandbConfig, doc="Weights & Biases tracking")


@dataclass
class SourceConfig:
    """One of the datasets a `dataset.sources` list concatenates."""

    name: str = setting(MISSING, "the source's name (messages; D4RL's file of that name)")
    path: str | None = setting(None, "its HDF5 file; null = d4rl_file in D4RL's folder, or minari_id")
    d4rl_file: str | None = setting(None, "its file name in D4RL's folder ($D4RL_DATASET_DIR or "
                                          "~/.d4rl/datasets)")
    minari_id: str | None = setting(None, "a local Minari dataset (NAMESPACE/NAME-vN, never downloaded), "
                                          "read when path is null")


@dataclass
class GenerateConfig:
    """How plas makes a dataset's missing file (dataset.path) itself."""

    level: str = setting(MISSING, "random (uniform actions, written by plas) | a level of D4RL's recipe with "
                                  "`collect` (medium, medium-replay, ...)")
    transitions: int | None = setting(None, "transitions of a random-level file",
                                      Rule(lambda v: v is None or v >= 1, "must be null or >= 1"))
    seed: int = setting(0, "seed of the data collection", SEED)
    collect: dict[str, Any] | None = setting(
        None, "plas-collect settings (keys of conf/collect.yaml) for D4RL's recipe with a SAC behaviour "
              "agent; null = random level only")


# ======== DatasetConfig ====================================================================================
# conf/dataset/*.yaml set these; one field each, `name: type = setting(default, "doc line", rule)`. A key
# that a dataset file sets and that is not a field here is refused when the config is composed.
@dataclass
class DatasetConfig:
    """The dataset: where its transitions come from, how to read them, the env to evaluate in."""

    name: str = setting(MISSING, "the dataset's name: run directories, D4RL's reference returns, messages",
                        FOLDER_NAME)
    env: str | None = setting(None, "env family of a D4RL dataset (hopper, antmaze, door, ...; "
                                    "conf/dataset/base/ENV.yaml); with level: the name and plas-collect's "
                                    "file")
    level: str | None = setting(None, "the D4RL dataset within its family (medium-replay, umaze-diverse, "
                                      "cloned, ...)")
    source: str = setting("d4rl", "where the data is read from (the source group, conf/source): d4rl (the "
                                  "files named here) | local | local-small (plas-collect's, "
                                  "data_dir/NAME.hdf5)",
                          one_of("d4rl", "local", "local-small"))
    env_id: str | None = setting(None, "Gymnasium id of the eval env (minari:ID = the env a Minari dataset "
                                       "records); null = training only, no evaluation")
    path: str | None = setting(None, "the HDF5 file (relative: from the launch directory); null = d4rl_file "
                                     "in D4RL's folder ($D4RL_DATASET_DIR or ~/.d4rl/datasets), or minari_id")
    d4rl_file: str | None = setting(None, "file name in D4RL's folder, read when path is null")
    minari_id: str | None = setting(None, "a local Minari dataset (NAMESPACE/NAME-vN; $MINARI_DATASETS_PATH "
                                          "or ~/.minari/datasets, never downloaded), read when path is null")
    hdf5_mismatch: str | None = setting(None, "why HDF5 files are refused for this dataset (their "
                                              "observations are not the eval env's); null = accepted")
    sources: list[Any] | None = setting(None, "datasets concatenated instead of one file (each: name, path, "
                                              "d4rl_file, minari_id); null = one file", items=SourceConfig)
    transitions: str = setting("qlearning", "qlearning (D4RL's qlearning_dataset) | next_observations (the "
                                            "file's own next_observations)",
                               one_of("qlearning", "next_observations"))
    max_episode_steps: int | None = setting(None, "episode limit of the eval env (the step at the limit is a "
                                                  "time-out); null = the env's own",
                                            Rule(lambda v: v is None or v >= 1, "must be null or >= 1"))
    max_action: float = setting(1.0, "actions lie in [-max_action, max_action] (checked against the env)",
                                POSITIVE)
    clip_actions: bool = setting(False, "clip the data's actions outside [-max_action, max_action] into it "
                                        "(the transitions clipped are counted on the console); false = "
                                        "refuse such data")
    obs_dim: int | None = setting(None, "observation size, checked against the data; null = the data's")
    action_dim: int | None = setting(None, "action size, checked against the data; null = the data's")
    ref_min_score: float | None = setting(None, "return of 0 normalised score; null (with ref_max_score) = "
                                                "the Minari dataset's metadata, else D4RL's by name, else "
                                                "none")
    ref_max_score: float | None = setting(None, "return of 100 normalised score; null with ref_min_score")
    generate: GenerateConfig | None = setting(None, "how to make the file at path when it is missing; null = "
                                                    "never made")
# ======== end of DatasetConfig =============================================================================


@dataclass
class Config:
    """A PLAS run (the `plas` command's config): the base of conf/config.yaml."""

    seed: int = setting(0, "seed of every random number generator of the run", SEED)
    device: str = setting("auto", "auto | cpu | cuda | cuda:N (auto = cuda when available)", DEVICE)
    flush_denormals: bool = setting(True, "CPU kernels treat subnormal floats (< 1.2e-38) as 0 (faster; "
                                          "BENCHMARKS.md)")
    cvae: CVAEConfig = setting(factory=CVAEConfig, doc="phase 1: the conditional VAE of the behaviour policy")
    policy: PolicyConfig = setting(factory=PolicyConfig, doc="phase 2: the latent actor and the twin critics")
    perturbation: PerturbationConfig = setting(factory=PerturbationConfig,
                                               doc="the optional perturbation layer (Latent+P)")
    dataset: DatasetConfig = setting(factory=DatasetConfig, doc="the dataset (the group conf/dataset/)")
    eval: EvalConfig = setting(factory=EvalConfig, doc="evaluations in the dataset's env")
    log: LogConfig = setting(factory=LogConfig, doc="the training log")
    checkpoint: CheckpointConfig = setting(factory=CheckpointConfig, doc="checkpoints")
    logger: LoggerConfig = setting(factory=LoggerConfig, doc="experiment tracking (the group conf/logger/)")
    cvae_cache_dir: str = setting(MISSING, "trained CVAEs are cached here, keyed by data, CVAE settings and "
                                           "seed (conf/config.yaml: $PLAS_CVAE_CACHE, else "
                                           "outputs/cvae_cache)")
    data_dir: str = setting(MISSING, "datasets plas makes itself go here (conf/config.yaml: $PLAS_DATA_DIR, "
                                     "else outputs/datasets)")
    cvae_lock_timeout: float | None = setting(
        None, "seconds a job waits for another job that is training the same CVAE (its lock in "
              "cvae_cache_dir) before it gives up; null = as long as it takes",
        Rule(lambda v: v is None or v > 0, "must be null or > 0"))


ConfigStore.instance().store(name=SCHEMA_NAME, node=Config)


# The settings plas-batched's members may differ in (plas.train.batched trains them as one batched model).
VARYING = ("seed", "policy.max_latent_action", "perturbation.epsilon")


# ---- the schema's keys -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Setting:
    """One key of the schema. The fields of each item of a list of groups are keyed `LIST[].FIELD`
    (dataset.sources[].path); on the command line the item's index takes the `[]`'s place."""

    key: str
    owner: type  # the dataclass the field belongs to
    name: str
    type: Any  # the annotation, resolved
    doc: str
    rule: Rule | None
    default: Any
    items: type | None  # the dataclass of each item (a list of groups of settings)

    @property
    def group(self) -> type | None:
        """The dataclass of a group of settings (cvae, dataset.generate, ...)."""
        base = _unwrap(self.type)[0]
        return base if isinstance(base, type) and is_dataclass(base) else None

    @property
    def free(self) -> bool:
        """Free-form (e.g. dataset.generate.collect): any key below it is accepted."""
        base = _unwrap(self.type)[0]
        return base is Any or typing.get_origin(base) is dict


def _unwrap(tp: Any) -> tuple[Any, bool]:
    """(the type without None, whether None is allowed)."""
    if typing.get_origin(tp) in (Union, types.UnionType) and type(None) in typing.get_args(tp):
        rest = [a for a in typing.get_args(tp) if a is not type(None)]
        return (rest[0] if len(rest) == 1 else Any), True
    return tp, False


def _walk(owner: type, prefix: str = "") -> Iterator[Setting]:
    hints = typing.get_type_hints(owner)
    for f in fields(owner):
        default = f.default_factory() if callable(f.default_factory) else f.default
        s = Setting(f"{prefix}{f.name}", owner, f.name, hints[f.name], f.metadata.get("doc", ""),
                    f.metadata.get("rule"), default, f.metadata.get("items"))
        yield s
        if s.group is not None:
            yield from _walk(s.group, f"{s.key}.")
        if s.items is not None:
            yield from _walk(s.items, f"{s.key}[].")


SETTINGS: dict[str, Setting] = {s.key: s for s in _walk(Config)}


def setting_for(key: str) -> Setting | None:
    """The setting a dotted key names (an index of a list of groups included: dataset.sources.0.path); for a
    key below a free-form setting, that setting; None for a key the schema lacks."""
    norm: list[str] = []
    s = None
    for part in key.split("."):
        if part.isdigit() and s is not None and s.items is not None:
            norm[-1] += "[]"
            continue
        norm.append(part)
        s = SETTINGS.get(".".join(norm))
        if s is None or s.free:
            return s
    return s


def _unknown(key: str, others: Sequence[str] = ()) -> str:
    """The refusal of a key the schema lacks, with the nearest key (an item's index kept:
    dataset.sources.0.x)."""
    indexes = re.findall(r"\.(\d+)(?=\.|$)", key)
    norm = re.sub(r"\.\d+(?=\.|$)", "[]", key)
    near = difflib.get_close_matches(norm, [*SETTINGS, *others], n=1, cutoff=0.75)
    if near and near[0].count("[]") <= len(indexes):
        meant = near[0]
        for i in indexes:
            meant = meant.replace("[]", f".{i}", 1)
        return f"unknown setting '{key}' (did you mean '{meant}'?)"
    return f"unknown setting '{key}' (python -m plas.config lists every setting)"


def _kind(s: Setting) -> str:
    """What a value of the setting must be, in words."""
    base, optional = _unwrap(s.type)
    origin = typing.get_origin(base)
    names = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}
    if s.items is not None:
        words = f"a list of groups of settings ({', '.join(f.name for f in fields(s.items))})"
    elif s.group is not None:
        words = f"a group of settings ({', '.join(f.name for f in fields(s.group))})"
    elif s.free:
        words = "a mapping"
    elif origin is list:
        item = (typing.get_args(base) or (Any,))[0]
        words = "a list of " + {int: "integers", float: "numbers", str: "strings"}.get(item, "values")
    else:
        words = names.get(base, str(base))
    return f"null or {words}" if optional else words


def _show(value: Any) -> str:
    text = repr(value) if isinstance(value, str) else str(value)
    # the line stays readable
    return text if len(text) <= 120 else f"{text[:100]}... ({len(text)} characters)"


# ---- checks of values --------------------------------------------------------------------------------------
def _check_value(path: str, s: Setting, value: Any, shown: Any = None, required: bool = True,
                 rules: bool = True) -> None:
    """The value of setting `s` at `path`, of its type already (OmegaConf checked it against the schema):
    finite, and (where `rules`) its rule, and each key of a group (or list of groups) in it."""
    shown = value if shown is None else shown
    if isinstance(value, float) and not math.isfinite(value):  # no rate, bound, weight or score is infinite
        raise SettingError(f"setting '{path}' must be a finite number, got {_show(shown)}")
    if rules and s.rule is not None and not s.rule.ok(value):
        got = f", got {_show(shown)}" if s.rule.show else ""
        raise SettingError(f"setting '{path}' {s.rule.says}{got}")
    if value is None:
        return
    if s.group is not None:
        _check_group(value, s.group, path, s.key, required, rules)
    elif s.items is not None:
        if not isinstance(value, (list, tuple, ListConfig)):
            raise SettingError(f"setting '{path}' must be {_kind(s)}, got {_show(shown)}")
        for i, item in enumerate(value):
            if not isinstance(item, (dict, DictConfig)):
                raise SettingError(f"setting '{path}' must be {_kind(s)}, got {_show(shown)}")
            _typed(item, s.items, f"{path}.{i}", f"{s.key}[]")
            _check_group(item, s.items, f"{path}.{i}", f"{s.key}[]", required, rules)


def _typed(node: Any, owner: type, path: str = "", skey: str = "") -> None:
    """A group of settings is of its dataclass's types: it is where it was composed on the schema (Hydra and
    OmegaConf checked each value then); any other (an item of a list of groups, a config built otherwise) is
    merged into the dataclass, which checks them. A key it lacks or a value of the wrong type is refused in
    one line."""
    if isinstance(node, DictConfig) and OmegaConf.get_type(node) is owner:
        return
    for k in node.keys():  # (Hydra's own node in a config composed with return_hydra_config)
        if not (not path and k == "hydra") and _join(skey, str(k)) not in SETTINGS:
            raise SettingError(_unknown(_join(path, str(k))))
    values = {f.name: v for f in fields(owner)
              if (v := _child(node, f.name, _join(path, f.name))) is not MISSING and v is not _UNRESOLVABLE}
    try:
        OmegaConf.merge(OmegaConf.structured(owner), values)
    except (ConfigKeyError, ValidationError) as e:
        key = str(e.full_key).split("[")[0]  # the setting, not an item of its list
        if isinstance(e, ConfigKeyError):
            raise SettingError(_unknown(_join(path, key))) from None
        s = SETTINGS.get(_join(skey, key))
        value = OmegaConf.select(OmegaConf.create(values), key, default=None, throw_on_missing=False)
        raise SettingError(f"setting '{_join(path, key)}' must be {_kind(s) if s else 'of its type'}, got "
                           f"{_show(value)}") from None


_UNRESOLVABLE = object()


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _child(node: Any, name: str, path: str | None = None) -> Any:
    """A group's value for a key: MISSING where absent or `???`, _UNRESOLVABLE for an interpolation that
    cannot be resolved here (e.g. minari:${dataset.minari_id} while the id is unset: its user reports it).
    With the key's `path` in the whole config, any other interpolation that fails (an unknown key, an unset
    environment variable without a default, a resolver's error) is refused."""
    if isinstance(node, DictConfig):
        if name not in node.keys() or OmegaConf.is_missing(node, name):
            return MISSING
        try:
            return node[name]
        except InterpolationToMissingValueError:
            return _UNRESOLVABLE
        except OmegaConfBaseException as e:
            if path is None:
                return _UNRESOLVABLE
            raw = OmegaConf.to_container(node, resolve=False).get(name)
            reason = str(e).strip().splitlines()[0].rstrip(".") if str(e).strip() else type(e).__name__
            raise SettingError(f"setting '{path}' is {_show(raw)}, which cannot be resolved: "
                               f"{reason}") from None
    value = node.get(name, MISSING)
    return MISSING if value == MISSING else value


def _check_group(node: Any, owner: type, path: str, skey: str, required: bool, rules: bool = True) -> None:
    """Each key of a group of settings is a field of `owner` (Hydra adds a `+key` to the schema's groups too);
    each value (of its type already: _typed) is finite and keeps its rule; where `required`, each field with a
    rule or without a default is set."""
    for k in node.keys():
        if not (not path and k == "hydra") and _join(skey, str(k)) not in SETTINGS:
            raise SettingError(_unknown(_join(path, str(k))))
    for f in fields(owner):
        s = SETTINGS[_join(skey, f.name)]
        value = _child(node, f.name, _join(path, f.name))
        if value is MISSING:
            if required and (s.rule is not None or s.default is MISSING):
                key = _join(path, f.name)
                raise SettingError(f"setting '{key}' is missing (set it with {key}=...)")
            continue
        if value is not _UNRESOLVABLE:
            _check_value(_join(path, f.name), s, value, required=required, rules=rules)


def _check_directories(cfg: DictConfig) -> None:
    """The directories plas writes to are directories (or can be made): neither they nor a folder on their
    path is a file. Whether they are writable is checked where plas is about to write (the CVAE cache may be
    read-only when it already holds the run's CVAE)."""
    for key in ("cvae_cache_dir", "data_dir"):
        value = OmegaConf.select(cfg, key, default=None, throw_on_missing=False)
        if not isinstance(value, str):
            continue
        path = resolve_path(value)
        for p in (path, *path.parents):
            if p.exists() or p.is_symlink():
                if not p.is_dir():
                    where = "" if p == path else f" ({p}, on its path, is not)"
                    raise SettingError(f"setting '{key}' must name a directory, got {path}{where}")
                break


def _check_references(cfg: DictConfig) -> None:
    ref = (cfg.dataset.ref_min_score, cfg.dataset.ref_max_score)
    if (ref[0] is None) != (ref[1] is None) or (ref[0] is not None and not ref[1] > ref[0]):
        raise SettingError("settings 'dataset.ref_min_score' and 'dataset.ref_max_score' must both be null, "
                           f"or numbers with max > min; got {ref}")


# The tracker of each logger.* group and the module it needs (installed by the `tracking` extra).
TRACKER_PACKAGES = {"tensorboard": "tensorboard", "mlflow": "mlflow", "wandb": "wandb"}


def _check_trackers(cfg: DictConfig) -> None:
    """An enabled tracker's package is installed (refused before anything is written, not at the first
    log)."""
    for name, module in TRACKER_PACKAGES.items():
        if cfg.logger[name].enabled and importlib.util.find_spec(module) is None:
            raise SettingError(f"setting 'logger.{name}.enabled' needs the {module} package, which is not "
                               "installed (pip install -e '.[tracking]')")


# the rules beyond one value: two keys tied, the file system, what is installed
CROSS_CHECKS: tuple[Callable[[DictConfig], None], ...] = (_check_references, _check_directories,
                                                          _check_trackers)


def validate(cfg: DictConfig) -> None:
    """Raise SettingError for the first invalid setting of a composed config: a key the schema lacks, a value
    of the wrong type, a field with a rule that is unset or breaks it, then the rules that tie two keys."""
    _typed(cfg, Config)
    _check_group(cfg, Config, "", "", required=True)
    for check in CROSS_CHECKS:
        check(cfg)


# ---- checks of command-line overrides ----------------------------------------------------------------------
def _parse(text: str) -> Override:
    try:
        return OverridesParser.create().parse_overrides([text])[0]
    except OverrideParseException as e:
        lines = [line.strip() for line in str(e).splitlines() if line.strip()]
        reason = next((line for line in lines if not line.startswith(("Error parsing override", "See "))),
                      "not an override")
        reason = re.sub(r" expecting \{[^}]*\}", "", reason)  # not the grammar's list of every token
        key, _, value = text.partition("=")
        if "~" in value:  # Hydra's grammar takes no bare ~; quoted, the path setting expands it
            reason = f"~ must be quoted: '{key}=\"{value}\"' (or write $HOME/...)"
        raise SettingError(f"cannot parse override '{text}': {reason}") from None


def _values(o: Override) -> list[Any]:
    """The values an override sets: one, or each of a discrete sweep (a,b,c / choice(...) / range(...));
    none for an interval(...) sweep (the sweeper samples in it) and for a deletion."""
    if o.is_delete():
        return []
    if o.is_sweep_override():
        return [Override._convert_value(v) for v in o.sweep_iterator()] if o.is_discrete_sweep() else []
    return [o.value()]


def _check_option(o: Override, group: str, options: list[str]) -> None:
    values = _values(o)
    for value in [v for item in values for v in (item if isinstance(item, list) else [item])]:  # a=[x,y]
        if value is None or not isinstance(value, str) or value in options:
            continue
        near = difflib.get_close_matches(value, options, n=1, cutoff=0.6)
        if near:
            hint = f"did you mean '{near[0]}'?"
        elif len(options) <= 12:
            hint = f"options: {', '.join(options)}"
        else:
            where = f": conf/{group}/*.yaml" if (Path(CONFIG_DIR) / group).is_dir() else ""
            hint = f"{len(options)} options{where}"
        raise SettingError(f"unknown {group} '{value}' ({hint})")


def _check_setting_value(key: str, s: Setting, value: Any, rules: bool) -> None:
    """A command-line value, converted as Hydra does (merged into the setting's group), then checked (its
    type, its keys, and where `rules` its rule)."""
    parent = key.rpartition(".")[0]
    if not _typed_as(value, _unwrap(s.type)[0]):
        raise SettingError(f"setting '{key}' must be {_kind(s)}, got {value!r}")
    try:
        node = OmegaConf.merge(OmegaConf.structured(s.owner), {s.name: value})
    except ConfigKeyError as e:
        raise SettingError(_unknown(f"{parent}.{e.full_key}" if parent else str(e.full_key))) from None
    except (ValidationError, OmegaConfBaseException):
        raise SettingError(f"setting '{key}' must be {_kind(s)}, got {value!r}") from None
    converted = _child(node, s.name)
    if converted is not MISSING and converted is not _UNRESOLVABLE:
        _check_value(key, s, converted, shown=value, required=False, rules=rules)


def _typed_as(value: Any, base: Any) -> bool:
    """Whether a command-line value of a number or flag setting is written as one: OmegaConf would turn
    seed='3' into 3 and flush_denormals=1 into true, which the command line should not mean. Null and
    interpolations (${...}) are left to the schema's checks."""
    if value is None or (isinstance(value, str) and "${" in value):
        return True
    if base is bool:
        return isinstance(value, bool)
    return base not in (int, float) or (isinstance(value, (int, float) if base is float else int)
                                        and not isinstance(value, bool))


def check_overrides(overrides: Sequence[str], each_value_a_run: bool = False) -> None:
    """Refuse (SettingError, one line) the command-line overrides Hydra would refuse with a generic message
    or silently accept: a malformed one, an unknown key (with or without `+`), an unknown group option, a
    value of the wrong type (each value of a discrete sweep too) or out of range. `hydra.*` keys and hydra/
    groups are Hydra's own; of an interval(...) sweep only the key is checked. A sweep's values are checked
    for type only (one out of range fails its own job, which the sweep records, and the others run), unless
    `each_value_a_run` (plas-batched's members, which no job checks on its own)."""
    parsed = [_parse(text) for text in overrides]
    with _hydra_ready(), listing_groups_once():
        loader = GlobalHydra.instance().config_loader()
        groups = loader.list_groups("")
        for o in parsed:
            key = o.key_or_group
            if not key:
                raise SettingError(f"cannot parse override '{o.input_line}': no key before '='")
            if key == "hydra" or o.is_hydra_override():
                continue
            o.config_loader = loader  # for glob(...) sweeps over a group's options
            if "." not in key and key.rpartition("/")[2] in loader.list_groups(key.rpartition("/")[0]):
                _check_option(o, key, loader.get_group_options(key))
                continue
            s = setting_for(key)
            if s is None:
                raise SettingError(_unknown(key, groups))
            if o.is_delete() and not (s.free and key.count(".") > s.key.count(".")):
                raise SettingError(f"setting '{key}' cannot be removed: the schema gives every setting a "
                                   f"value (set it instead: {key}=...)")
            if s.free and key.count(".") > s.key.count("."):  # below a free-form setting: anything goes
                continue
            for value in _values(o):
                _check_setting_value(key, s, value, rules=each_value_a_run or not o.is_sweep_override())


# ---- the composed config as the schema's typed object ------------------------------------------------------
def to_config(cfg: DictConfig) -> Config:
    """The composed config as the schema's typed object (dataclasses, resolved): what the code below the
    command line reads, once converted at the edge."""
    return OmegaConf.to_object(cfg)


def composition_error(e: BaseException, settings: Sequence[str] | None = None, listed_in: str = "") -> str:
    """One line for an error Hydra or OmegaConf raised while composing (a config file's unknown key or wrong
    value, a missing config, ...): the schema's words where the error names a key, else the error's first
    paragraph and its cause's first line. For another config than the schema's (plas-collect's), `settings`
    are its keys, for the near miss of an unknown one, and `listed_in` says where they are listed."""
    chain: list[BaseException] = []
    x: BaseException | None = e
    while x is not None and all(x is not c for c in chain):
        chain.append(x)
        x = x.__cause__ or x.__context__
    where = re.match(r"In '([^']+)': \w+ raised while composing", str(e))
    where = f" (in {where.group(1)})" if where else ""
    for x in chain:
        key = getattr(x, "full_key", None)
        if isinstance(x, (ConfigKeyError, ConfigAttributeError)) and key:
            if settings is None:
                return _unknown(str(key)) + where
            near = difflib.get_close_matches(str(key), list(settings), n=1, cutoff=0.75)
            return f"unknown setting '{key}' ({f'did you mean {near[0]!r}?' if near else listed_in})" + where
        if isinstance(x, InterpolationResolutionError) and key:  # e.g. hydra.run.dir=${nope}
            return f"setting '{key}' cannot be resolved: {str(x).strip().splitlines()[0]}" + where
        if (isinstance(x, ValidationError) and key and settings is None
                and (s := setting_for(str(key))) is not None):
            return f"setting '{key}' must be {_kind(s)}, got {getattr(x, 'value', None)!r}" + where
    parts: list[str] = []
    for x in chain[:2]:
        text = str(x).strip().split("\n\n")[0]
        first = " ".join(line.strip() for line in text.splitlines() if line.strip()
                         and not line.strip().startswith(("full_key:", "reference_type=", "object_type=")))
        if first and first not in parts:
            parts.append(first.rstrip("."))
    return ": ".join(parts) or type(e).__name__


def describe() -> str:
    """Every setting, one line each: key, type, default, doc line (the schema is the documentation)."""
    rows = []
    for s in SETTINGS.values():
        value = {None: "null", True: "true", False: "false"}.get(s.default, s.default) \
            if isinstance(s.default, (bool, type(None))) else _show(s.default)
        default = "(required)" if s.default is MISSING else ("" if s.group else f"= {value}")
        rule = f"; {s.rule.says}" if s.rule is not None and s.rule.show else ""
        rows.append(f"{s.key}: {_kind(s)} {default}".rstrip() + f"{rule}\n    {s.doc}")
    return "\n".join(rows)


if __name__ == "__main__":
    print(describe())
