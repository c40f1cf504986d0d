"""Adds the repository's sweeps/ directory to Hydra's config search path, so `plas -m +sweep=figure6` finds
sweeps/sweep/figure6.yaml and `hydra/launcher=slurm` finds sweeps/hydra/launcher/slurm.yaml."""


import os
from pathlib import Path

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

# hydra_plugins/plas_sweeps/search_path.py -> the repository root; PLAS_SWEEPS_DIR points elsewhere (e.g. a
# lab's own sweep collection laid out the same way: <dir>/sweep/*.yaml).
SWEEPS_DIR = Path(os.environ.get("PLAS_SWEEPS_DIR") or Path(__file__).resolve().parents[2] / "sweeps")


class PlasSweepsSearchPath(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        if SWEEPS_DIR.is_dir():
            search_path.append(provider="plas-sweeps", path=f"file://{SWEEPS_DIR}")
