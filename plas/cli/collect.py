"""The `plas-collect` command: a Hydra app whose config is conf/collect.yaml; one job = one dataset.

Its settings, output path, work folder and the disk space the collection needs are checked before anything is
trained (plas.data.collect.preflight); these and Hydra's own errors end in one line, exit code 2."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from plas.cli import fail
from plas.cli.composing import COMPOSING, remove_made_folders, run_app
from plas.config import CONFIG_DIR
from plas.data.collect.recipe import CollectError, collect, collect_keys
from plas.data.transitions import DatasetError
from plas.train import interrupt
from plas.train.interrupt import Interrupted


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="collect")
def app(cfg: DictConfig) -> str:
    COMPOSING.done()
    try:
        return str(collect(cfg))
    except ModuleNotFoundError as e:
        if e.name != "stable_baselines3":
            raise
        fail("plas-collect", "SAC needs stable-baselines3: pip install -e '.[collect]'")
    except KeyboardInterrupt as e:  # Ctrl-C, SIGTERM (a Slurm pre-emption), SIGHUP: plas.train.interrupt
        name = e.name if isinstance(e, Interrupted) else "SIGINT"
        print(f"plas-collect: interrupted by {name}; run the same command again to resume from the last "
              "checkpoint", file=sys.stderr)
        sys.exit(e.exit_code if isinstance(e, Interrupted) else 130)
    except (CollectError, DatasetError) as e:
        _discard_log_dir(Path(HydraConfig.get().runtime.output_dir))
        fail("plas-collect", str(e))


def _discard_log_dir(log_dir: Path) -> None:
    """Hydra makes the job's log folder (work_dir/logs/...) before the job starts: a refused collection
    removes it, and the folders above it that this command made and leaves empty, so that it leaves
    nothing."""
    if not log_dir.is_dir() or any(p.name != ".hydra" and p.suffix != ".log" for p in log_dir.iterdir()):
        return
    shutil.rmtree(log_dir, ignore_errors=True)
    remove_made_folders(log_dir)


def main() -> None:
    with interrupt.handling():  # (SIGTERM would otherwise kill the collection without a word)
        run_app("plas-collect", app, collect_keys(), "conf/collect.yaml lists every setting")


if __name__ == "__main__":
    main()
