"""The `plas-collect` command: a Hydra app whose config is conf/collect.yaml; one job = one dataset."""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from plas.cli import fail
from plas.config import CONFIG_DIR
from plas.data.collect.recipe import CollectError, collect
from plas.data.transitions import DatasetError


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="collect")
def main(cfg: DictConfig) -> str:
    try:
        return str(collect(cfg))
    except ModuleNotFoundError as e:
        if e.name != "stable_baselines3":
            raise
        fail("plas-collect", "SAC needs stable-baselines3: pip install -e '.[collect]'")
    except KeyboardInterrupt:
        print("plas-collect: interrupted; run the same command again to resume from the last checkpoint",
              file=sys.stderr)
        sys.exit(130)
    except (CollectError, DatasetError) as e:
        fail("plas-collect", str(e))


if __name__ == "__main__":
    main()
