"""D4RL's normalised score: 100 * (R - R_random) / (R_expert - R_random), with D4RL's reference returns."""

from __future__ import annotations

# (REF_MIN, REF_MAX) per environment family; maze2d uses the v1 numbers (as the paper's Table 5).
_LOCOMOTION = {
    "hopper": (-20.272305, 3234.3),
    "halfcheetah": (-280.178953, 12135.0),
    "walker2d": (1.629008, 4592.3),
}
_MAZE2D = {
    "maze2d-umaze": (23.85, 161.86),
    "maze2d-medium": (13.13, 277.39),
    "maze2d-large": (6.7, 273.99),
}
_MAZE2D_V0 = {
    "maze2d-umaze": (0.94, 62.6),
    "maze2d-medium": (5.77, 85.14),
    "maze2d-large": (4.83, 191.99),
}
_ADROIT = {
    "pen": (96.262799, 3076.8331017826877),
    "hammer": (-274.856578, 12794.134825156867),
    "door": (-56.512833, 2880.5693087298737),
    "relocate": (-6.425911, 4233.877797728884),
}
_LOCOMOTION_LEVELS = ("random", "medium", "medium-replay", "medium-expert", "medium-expert-b", "expert")
_ADROIT_LEVELS = ("human", "cloned", "expert")
_ANTMAZE_TASKS = (
    "umaze", "umaze-diverse", "medium-play", "medium-diverse", "large-play", "large-diverse",
)
_KITCHEN_TASKS = ("complete", "partial", "mixed")


def _build_table() -> dict[str, tuple[float, float]]:
    table: dict[str, tuple[float, float]] = {}
    for env, ref in _LOCOMOTION.items():
        for level in _LOCOMOTION_LEVELS:
            table[f"{env}-{level}"] = ref
    table.update(_MAZE2D)
    for name, ref in _MAZE2D_V0.items():
        table[f"{name}-v0"] = ref
    for task in _ANTMAZE_TASKS:
        table[f"antmaze-{task}"] = (0.0, 1.0)
    for env, ref in _ADROIT.items():
        for level in _ADROIT_LEVELS:
            table[f"{env}-{level}"] = ref
    for task in _KITCHEN_TASKS:
        table[f"kitchen-{task}"] = (0.0, 4.0)
    return table


REF_SCORES: dict[str, tuple[float, float]] = _build_table()


def canonical_name(dataset_name: str) -> str:
    """Strip D4RL version suffixes (-v0/-v1/-v2) and project suffixes (-local, (a)/(b)) from a name."""
    name = dataset_name.strip().lower().replace("_", "-")
    name = name.replace("(a)", "").replace("(b)", "-b")
    for suffix in ("-local", "-small"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    if name.startswith("maze2d") and name.endswith("-v0"):
        return name  # maze2d v0 has its own reference returns
    for v in ("-v0", "-v1", "-v2"):
        if name.endswith(v):
            name = name[: -len(v)]
    return name


def reference_scores(dataset_name: str) -> tuple[float, float]:
    """(REF_MIN, REF_MAX) for a dataset name such as 'hopper-medium-replay' or 'hopper_medium-v2'."""
    key = canonical_name(dataset_name)
    if key not in REF_SCORES:
        raise KeyError(
            f"no D4RL reference returns for dataset '{dataset_name}' (known: "
            f"{', '.join(sorted(REF_SCORES))}); set dataset.ref_min_score and dataset.ref_max_score in its "
            "config"
        )
    return REF_SCORES[key]


def normalized_score(dataset_name: str, raw_return: float) -> float:
    """D4RL normalised score on the 0-100 scale; raises KeyError for an unknown dataset."""
    lo, hi = reference_scores(dataset_name)
    return 100.0 * (float(raw_return) - lo) / (hi - lo)
