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

import shutil
import sys
from contextlib import nullcontext
from pathlib import Path

import hydra
from hydra._internal.utils import get_args_parser
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from plas.cli import DIVERGED_EXIT, fail
from plas.cli.composing import COMPOSING, remove_made_folders, run_app
from plas.common import is_locked, storage_problem
from plas.config import CONFIG_DIR, SettingError, check_overrides, listing_groups_once
from plas.train import interrupt
from plas.train.console import console_log
from plas.train.interrupt import Interrupted


def import_the_run() -> None:
    """The training machinery (torch, the data, the sweeps' Optuna module), imported once the settings are
    checked, by the job (the app, in whichever process a launcher runs it) and the .hydra record's resolver:
    `plas --help` and every refusal of a bad setting answer without it (BENCHMARKS.md, "CLI start")."""
    global DatasetError, UnsafeFile, multirun_job, CONSOLE, LOCK, OUR_FILES, RunBusy, RunRefused, run
    global behaviour_line
    from plas.data.sources import behaviour_line
    from plas.data.transitions import DatasetError
    from plas.files import UnsafeFile
    from plas.sweeps.job import multirun_job
    from plas.train.run_dir import CONSOLE, LOCK, OUR_FILES, RunBusy, RunRefused
    from plas.train.runner import run


def _hydra_record(output_dir: str) -> str | None:
    from plas.train.run_dir import hydra_record_dir

    return hydra_record_dir(output_dir)


# conf/config.yaml's hydra.output_subdir: Hydra writes its .hydra record only for a new run (plas.train.run_dir)
OmegaConf.register_new_resolver("plas_hydra_record", _hydra_record, replace=True, use_cache=False)


class UserError(Exception):
    """Bad settings or data: reported as one line, before any training."""


def _discard_if_fresh(run_dir: Path) -> None:
    """Hydra creates the run directory before the job starts; if the job is refused before writing anything
    of its own, remove what Hydra put there so a bad command leaves nothing behind."""
    if run_dir.is_dir() and not any((run_dir / name).exists() for name in OUR_FILES):
        shutil.rmtree(run_dir, ignore_errors=True)
        remove_made_folders(run_dir)


def task(cfg: DictConfig, on_eval=None) -> dict:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    # in the job's own process, whichever launcher started it; not into a directory another process runs in
    # (the run then refuses, RunBusy)
    with console_log([] if is_locked(run_dir / LOCK) else [run_dir / CONSOLE]):
        return _task(cfg, run_dir, on_eval)


def _task(cfg: DictConfig, run_dir: Path, on_eval) -> dict:
    hc = HydraConfig.get()
    group_dir = Path(str(hc.sweep.dir)) if hc.mode == RunMode.MULTIRUN else None  # a sweep: one tracker group
    try:
        summary = run(cfg, run_dir, on_eval=on_eval, group_dir=group_dir)
    except (SettingError, DatasetError, RunRefused, UnsafeFile, ValueError) as e:
        if isinstance(e, ValueError) and not isinstance(e, (SettingError, DatasetError)) and "setting '" not in str(e):
            raise
        if not isinstance(e, RunBusy):  # (a busy directory is another process's: leave it as it is)
            _discard_if_fresh(run_dir)
        if hc.mode == RunMode.MULTIRUN:
            raise UserError(str(e)) from None  # the launcher records the failed job; the sweep goes on
        fail("plas", str(e))
    except Interrupted as e:  # `main` says how to resume: the same command, in the same run / sweep directory
        e.run_dir = group_dir or run_dir
        e.dir_key = "hydra.run.dir" if group_dir is None else "hydra.sweep.dir"
        raise
    except OSError as e:  # a full disk, a read-only directory, a CVAE lock held too long: one line
        line = storage_problem(e)
        if line is None:
            raise
        if hc.mode == RunMode.MULTIRUN:
            raise UserError(line) from None
        fail("plas", line)
    print(f"[plas] {summary['status']}: dataset {summary['dataset']}; results in {run_dir}", flush=True)
    for line in end_lines(summary, cfg):
        print(f"[plas]   {line}", flush=True)
    if summary["status"] == "diverged" and hc.mode != RunMode.MULTIRUN:  # a sweep records it and goes on
        print(f"plas: {summary.get('error')}", file=sys.stderr)
        sys.exit(DIVERGED_EXIT)
    return summary


def end_lines(summary: dict, cfg: DictConfig) -> list[str]:
    """The policy, the decoder baseline and the data's behaviour side by side: return (normalised score)."""
    def cell(ret, score) -> str:
        return "-" if ret is None else f"{ret:.1f}" + ("" if score is None else f" ({score:.1f})")

    k = summary.get("last_k")
    lines = [f"policy, final evaluation:     {cell(summary.get('final_return'), summary.get('final_normalized_score'))}"]
    if summary.get("last_k_return") is not None and k and k > 1:
        lines.append(f"policy, mean of last {k:<2} evals: "
                     f"{cell(summary['last_k_return'], summary.get('last_k_normalized_score'))}")
    base = summary.get("decoder_baseline")
    if base:
        lines.append(f"decoder baseline (z = 0):     {cell(base['return_mean'], base['normalized_score'])}")
    # the data's own level, from the files' metadata, to compare with
    if line := behaviour_line(cfg.dataset, summary.get("dataset_files") or []):
        lines.append(line)
    return lines


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def app(cfg: DictConfig):
    COMPOSING.done()  # (ComposingDone has, unless hydra.callbacks was overridden)
    import_the_run()
    if HydraConfig.get().mode == RunMode.MULTIRUN:
        return multirun_job(cfg, task)  # Optuna reporting and the sweep's summary table
    return task(cfg)


def schema_overrides(argv: list[str]) -> list[str] | None:
    """The overrides of a `plas` command line (parsed as Hydra parses it), or None where another config or an
    extra config directory is named (the schema and conf/'s group options may not be what applies)."""
    parser = get_args_parser()
    parser.error = lambda message: fail("plas", message)  # argparse's usage + error, in the one-line form
    args = parser.parse_args(argv)
    if args.config_name not in (None, "config") or args.config_path or args.config_dir or args.shell_completion:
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


def main() -> None:
    """`plas [OVERRIDES]`: the overrides checked against the schema, then the Hydra app."""
    overrides = schema_overrides(sys.argv[1:])
    if overrides is not None:
        try:
            check_old_spellings(overrides)
            check_overrides(overrides)
        except SettingError as e:
            fail("plas", str(e))
    helping = any(arg in ("--help", "-h", "--hydra-help") for arg in sys.argv[1:])
    with interrupt.handling(), listing_groups_once() if helping else nullcontext():
        try:
            run_app("plas", app)
        except Interrupted as e:
            command = (["python", "-m", "plas"] if sys.argv[0].endswith("__main__.py") else ["plas"]) + sys.argv[1:]
            interrupt.say_and_exit(interrupt.resume_line("plas", command, e, e.dir_key), e)


if __name__ == "__main__":
    main()
