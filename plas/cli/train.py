"""The `plas` command: a Hydra app whose config root is conf/config.yaml; one job = one PLAS run.

Before Hydra composes anything, the command line's overrides are checked against the schema (plas.config:
unknown keys, also with `+`, with the key that was meant; unknown group options; types; ranges), and what
Hydra itself refuses while composing (a config file's unknown key, a malformed override, ...) is reported the
same way: one line `plas: error: ...`, exit code 2, and no run directory left behind. A run that diverges
ends with exit code 3 (DIVERGED_EXIT) once its summary.json records it. A run stopped by a full disk, a
read-only directory or a CVAE lock held too long ends with one line naming the file, exit code 2. Ctrl-C and
SIGTERM stop a run with status `interrupted` and one line with the command that resumes it
(plas.train.interrupt), exit code 130 / 143.
"""

from __future__ import annotations

import argparse
import io
import sys
from contextlib import nullcontext, redirect_stdout
from pathlib import Path

import hydra
from hydra._internal.utils import get_args_parser
from omegaconf import DictConfig, OmegaConf

from plas.cli import fail
from plas.cli.composing import COMPOSING, run_app
from plas.config import CONFIG_DIR, SettingError, check_overrides, listing_groups_once
from plas.train import interrupt
from plas.train.interrupt import Interrupted


def _hydra_record(output_dir: str) -> str | None:
    from plas.train.run_dir import hydra_record_dir

    return hydra_record_dir(output_dir)


# conf/config.yaml's hydra.output_subdir: Hydra writes its .hydra record only for a new run
# (plas.train.run_dir)
OmegaConf.register_new_resolver("plas_hydra_record", _hydra_record, replace=True, use_cache=False)


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def app(cfg: DictConfig):
    COMPOSING.done()  # (ComposingDone has, unless hydra.callbacks was overridden)
    # the run's machinery (torch, the data, the sweeps' Optuna module), once the settings are checked:
    # `plas --help` and every refusal of a bad setting answer without it (BENCHMARKS.md, "CLI start")
    from plas.cli.job import job

    return job(cfg)


def parse(argv: list[str]) -> argparse.Namespace:
    """A `plas` command line parsed as Hydra parses it (argparse's usage + error in the one-line form)."""
    parser = get_args_parser()
    parser.error = lambda message: fail("plas", message)
    return parser.parse_args(argv)


def schema_overrides(args: argparse.Namespace) -> list[str] | None:
    """The overrides of a parsed `plas` command line, or None where another config or an extra config
    directory is named (the schema and conf/'s group options may not be what applies)."""
    if (args.config_name not in (None, "config") or args.config_path or args.config_dir
            or args.shell_completion):
        return None
    return list(args.overrides)


def check_old_spellings(overrides: list[str]) -> None:
    """`dataset=hopper-medium-replay-local` (a file that became `source=local`) is refused with its new
    spelling."""
    for override in overrides:
        key, _, values = override.partition("=")
        if key.lstrip("+") != "dataset":
            continue
        for value in values.split(","):
            if (Path(CONFIG_DIR) / "dataset" / f"{value.strip()}.yaml").is_file():
                continue  # an option of conf/dataset/ (the data module is not imported for it)
            from plas.data.sources import old_dataset_spelling

            if new := old_dataset_spelling(value.strip()):
                raise SettingError(f"dataset '{value.strip()}' is now spelled `{new}`")


def hydra_cfg_resolved(argv: list[str], args: argparse.Namespace) -> list[str] | None:
    """`plas --cfg hydra --resolve`: Hydra resolves the hydra node alone, where `hydra.run.dir`'s
    `${dataset.name}` is not found. The command line (argv, parsed as `args`) that prints the whole config
    instead (the hydra node is then resolved against the run's settings), or None for any other one."""
    if args.cfg != "hydra" or not args.resolve or args.package is not None:
        return None
    out, swapped = [], False
    for i, arg in enumerate(argv):
        before = argv[i - 1] if i else ""
        if not swapped and arg == "hydra" and before in ("--cfg", "-c"):
            arg, swapped = "all", True
        elif not swapped and arg in ("--cfg=hydra", "-c=hydra"):
            arg, swapped = arg.replace("hydra", "all"), True
        out.append(arg)
    return out if swapped else None


def print_hydra_node(argv: list[str]) -> None:
    """Run the app with `--cfg all --resolve` (argv from hydra_cfg_resolved) and print only its hydra node, as
    `--cfg hydra` prints it."""
    saved, sys.argv = sys.argv, [sys.argv[0], *argv]
    try:
        with redirect_stdout(io.StringIO()) as text:
            run_app("plas", app)
    finally:
        sys.argv = saved
    sys.stdout.write(OmegaConf.to_yaml({"hydra": OmegaConf.create(text.getvalue()).hydra}))


def main() -> None:
    """`plas [OVERRIDES]`: the overrides checked against the schema, then the Hydra app."""
    args = parse(sys.argv[1:])
    overrides = schema_overrides(args)
    if overrides is not None:
        try:
            check_old_spellings(overrides)
            check_overrides(overrides)
        except SettingError as e:
            fail("plas", str(e))
    if (printing := hydra_cfg_resolved(sys.argv[1:], args)) is not None:
        print_hydra_node(printing)
        return
    helping = any(arg in ("--help", "-h", "--hydra-help") for arg in sys.argv[1:])
    with interrupt.handling(), listing_groups_once() if helping else nullcontext():
        try:
            run_app("plas", app)
        except Interrupted as e:
            program = ["python", "-m", "plas"] if sys.argv[0].endswith("__main__.py") else ["plas"]
            command = program + sys.argv[1:]
            interrupt.say_and_exit(interrupt.resume_line("plas", command, e, e.dir_key), e)


if __name__ == "__main__":
    main()
