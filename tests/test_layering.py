"""The import rules of plas, analysis and hydra_plugins, read from the source with `ast` (nothing
is imported):

- no import circles between modules;
- the layers, lowest first: plas.config / plas.utils < plas.envs < plas.data < plas.algo < plas.train /
  plas.policy < plas.sweeps < plas.cli / plas's __init__ (it re-exports load_policy) (and hydra_plugins above
  them); a module imports its own layer or lower ones only;
- plas.algo imports only torch, the standard library, plas.algo, plas.data.batch (the Batch type) and
  plas.config (the settings' types);
- analysis reads run directories: of plas it imports plas.data.scores and plas.train.run_dir only;
- nothing imports the benchmark (plas.bench), which may itself import anything;
- no imports inside functions, except the optional heavy extras of HEAVY_EXTRAS, the Hydra plugins' lazy
  imports of plas, and the commands' imports of the training machinery once their settings are checked
  (DEFERRED).

Module-level imports under `if TYPE_CHECKING:` count like any other. The checker is tested on a synthetic tree
with one violation of each kind, so an empty list from the real tree means something."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("plas", "analysis", "hydra_plugins")

# Lowest first; a module may import first-party modules of its own layer or a lower one. The longest matching
# package decides a module's layer; a plas module or package missing here is reported (give it a layer).
LAYERS = {
    "plas": 6,  # plas/__init__.py only (the version and the public API it re-exports lazily: load_policy)
    "plas.config": 0,
    "plas.utils": 0,
    "plas.config_tree": 0,  # composing conf/ outside an app, the settings digest (re-exported by plas.config)
    "plas.common": 0,  # plas.utils' helpers that need no torch (the commands import them before the check)
    "plas.files": 0,
    "plas.envs": 1,
    "plas.data": 2,
    "plas.algo": 3,
    "plas.train": 4,
    "plas.policy": 4,  # the policy file: written by the runner, read by plas-eval and users
    "plas.sweeps": 5,
    "plas.cli": 6,
    "plas.__main__": 6,
    "hydra_plugins": 7,
}
BENCH = "plas.bench"  # a leaf: imports anything, imported by nothing
ALGO = "plas.algo"
ALGO_MAY_IMPORT = ("plas.data.batch", "plas.config")  # first-party, beside plas.algo itself
ALGO_THIRD_PARTY = ("torch",)
ANALYSIS = "analysis"
ANALYSIS_MAY_IMPORT = ("plas.data.scores", "plas.train.run_dir")  # first-party, beside analysis itself
PLUGINS = "hydra_plugins"

# Third-party packages that may be imported inside a function: optional extras (not installed by the core
# dependencies) or ones whose import is slow and that only one code path needs. Everything else is imported
# at the top of its module.
HEAVY_EXTRAS = {
    "minari": "the robotics extra (local Minari datasets); pulls jax",
    "gymnasium_robotics": "the robotics extra (PointMaze, AntMaze, Adroit, FrankaKitchen envs)",
    "mujoco": "loads the native MuJoCo library; only the gymnasium-robotics workaround needs the module "
              "itself",
    "stable_baselines3": "the collect extra (the SAC behaviour agent)",
    "rliable": "the analysis extra (pulls arch and scipy); needs a compatibility shim at import",
    "scipy": "the analysis extra; an Optuna search's lcb aggregate needs only its t quantile "
             "(plas.sweeps.aggregate)",
    "d3rlpy": "the benchmark's comparison, installed in a virtual environment of its own",
    "psycopg2": "the sweeps extra (PostgreSQL storage for shared Optuna studies)",
    "onnxruntime": "the export extra (checks an exported ONNX file)",
    "mlflow": "the tracking extra (logger=mlflow); its import takes over a second of CPU, which no other run "
              "pays",
    "wandb": "the tracking extra (logger=wandb); imported only by a run that logs to W&B",
}

# First-party modules a command imports inside a function, once its settings are checked: its --help and every
# refusal of a bad setting answer without torch and the training machinery (BENCHMARKS.md, "CLI start").
# (the importing module, the modules it may import so) -> why
DEFERRED = {
    ("plas.cli.train", ("plas.cli.job", "plas.data.sources", "plas.train.run_dir")):
        "the run (torch, the data, the sweeps' Optuna module): imported by the app's job and the .hydra "
        "record's resolver, and for the refusal of an old dataset spelling",
    ("plas.cli.batched", ("plas.train.batched", "plas.train.completion", "plas.train.outcome",
                          "plas.train.prepare")):
        "the batched training (torch), imported once the overrides are checked",
}


def _deferred(module: str, name: str) -> bool:
    return any(module == m and any(_under(name, t) for t in targets) for m, targets in DEFERRED)


def _under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def find_modules(root: Path, packages=PACKAGES) -> dict[str, Path]:
    """Dotted module name -> file, for every .py file of the packages under root."""
    modules = {}
    for pkg in packages:
        for f in sorted((root / pkg).rglob("*.py")):
            parts = list(f.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = f
    return modules


def _imports(tree: ast.Module, module: str, is_package: bool):
    """(imported dotted names, line, inside a function) for each import statement of a module."""
    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                yield [a.name for a in child.names], child.lineno, in_function
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:  # relative: from the module's package, one level up per extra dot
                    here = module.split(".") if is_package else module.split(".")[:-1]
                    here = here[: len(here) - child.level + 1]
                    base = ".".join(here + ([base] if base else []))
                # `from X import a`: a may be a submodule (X.a) or a name defined in X
                yield [f"{base}.{a.name}" for a in child.names], child.lineno, in_function
            yield from visit(child, inner)
    yield from visit(tree, False)


def _layer(module: str) -> int | None:
    if module in LAYERS:
        return LAYERS[module]
    best = max((p for p in LAYERS if p != "plas" and module.startswith(p + ".")), key=len, default=None)
    return None if best is None else LAYERS[best]


def _circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(edges) + 100))
    try:
        for v in sorted(edges):
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(limit)
    return found


def check(root: Path, packages=PACKAGES) -> tuple[dict[str, Path], dict[str, set[str]], list[str]]:
    """(modules, first-party import edges, violations of the rules) for the packages under root."""
    modules = find_modules(root, packages)

    def resolve(name: str) -> str | None:  # the first-party module a dotted name lives in
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    stdlib = set(sys.stdlib_module_names)
    edges: dict[str, set[str]] = {m: set() for m in modules}
    problems = []
    for module, path in modules.items():
        where = path.relative_to(root)
        tree = ast.parse(path.read_text(), str(path))
        for names, line, in_function in _imports(tree, module, path.name == "__init__.py"):
            for name in names:
                target = resolve(name)
                top = name.split(".")[0]
                at = f"{where}:{line}: {module} imports {name}"
                # allowed inside functions: heavy optional extras, the Hydra plugins' imports of plas, and
                # plas/__init__.py's PEP 562 __getattr__ (plas.load_policy without torch on every plas import)
                lazy_api = module == "plas" and name == "plas.policy"
                if in_function and not (top in HEAVY_EXTRAS or lazy_api or _deferred(module, name)
                                        or (_under(module, PLUGINS) and _under(name, "plas"))):
                    problems.append(f"{at} inside a function (lazy imports are for HEAVY_EXTRAS only: move "
                                    "it to the top of the module)")
                if target is None:  # third-party or standard library
                    if (_under(module, ALGO) and top not in stdlib and top not in ALGO_THIRD_PARTY
                            and top != "__future__"):
                        problems.append(f"{at}: plas.algo imports only torch and the standard library "
                                        "among outside packages")
                    continue
                if target == module:
                    continue
                edges[module].add(target)
                if _under(target, BENCH) and not _under(module, BENCH):
                    problems.append(f"{at}: nothing imports the benchmark ({BENCH})")
                elif _under(module, BENCH):
                    continue  # the benchmark is a leaf and measures anything
                elif _under(module, ANALYSIS):
                    if not _under(target, ANALYSIS) and target not in ANALYSIS_MAY_IMPORT:
                        problems.append(f"{at}: analysis imports only {' and '.join(ANALYSIS_MAY_IMPORT)} of "
                                        "plas (it reads run directories)")
                elif _under(target, ANALYSIS):
                    problems.append(f"{at}: nothing but analysis imports analysis")
                elif _under(module, ALGO) and not _under(target, ALGO) and target not in ALGO_MAY_IMPORT:
                    problems.append(f"{at}: plas.algo imports only plas.algo, {', '.join(ALGO_MAY_IMPORT)} "
                                    "of plas")
                else:
                    src, dst = _layer(module), _layer(target)
                    if src is None or dst is None:
                        unknown = module if src is None else target
                        problems.append(f"{at}: {unknown} has no layer (add its package to LAYERS)")
                    elif dst > src:
                        problems.append(f"{at}: layer {src} imports layer {dst} (lower layers never import "
                                        "higher ones: config/utils < envs < data < algo < train < sweeps "
                                        "< cli < hydra_plugins)")
    problems += [f"circle: {' <-> '.join(c)}" for c in _circles(edges)]
    return modules, edges, sorted(set(problems))


def test_this_tree_keeps_the_rules():
    modules, edges, problems = check(ROOT)
    # the checker sees the tree: known modules and known imports
    assert len(modules) > 40 and "plas.algo.plas" in modules and "analysis.runs" in modules
    assert "plas.algo.plas" in edges["plas.train.runner"] and "plas.train.run_dir" in edges["analysis.runs"]
    assert not problems, "import rules broken:\n" + "\n".join(problems)


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


# A tree that keeps every rule, including each allowed exception; the broken tree adds one violation of each
# kind.
CLEAN = {
    "plas/__init__.py": "",
    "plas/config.py": "from dataclasses import dataclass\n",
    "plas/utils.py": "import json\n\nimport torch\n",
    "plas/envs/__init__.py": "",
    "plas/envs/registry.py": "import gymnasium\n\n\ndef robotics():\n    import gymnasium_robotics\n"
                             "    return gymnasium_robotics\n",
    "plas/data/__init__.py": "",
    "plas/data/batch.py": "import torch\n\nfrom plas.envs.registry import gymnasium\n",
    "plas/algo/__init__.py": "from plas.algo.core import step\n",
    "plas/algo/core.py": "from typing import TYPE_CHECKING\n\nimport torch\n\n"
                         "from plas.data.batch import torch as t\n"
                         "\nif TYPE_CHECKING:\n    from plas.config import dataclass\n\n\n"
                         "def step():\n    pass\n",
    "plas/train/__init__.py": "",
    "plas/train/run_dir.py": "import json\n\nfrom plas.utils import json as j\n",
    "plas/train/runner.py": "from plas.algo import step\nfrom plas.train import run_dir\n",
    "plas/bench/__init__.py": "",
    "plas/bench/__main__.py": "import numpy\n\nfrom plas.train.runner import step\n",
    "analysis/__init__.py": "",
    "analysis/runs.py": "import pandas\n\nfrom plas.train.run_dir import json\n",
    "hydra_plugins/p/__init__.py": "",
    "hydra_plugins/p/plugin.py": "import hydra\n\n\ndef sweep():\n    from plas.train.runner import step\n"
                                 "    return step\n",
}
BROKEN = {
    "plas/train/a.py": "from plas.train import b\n",  # a circle
    "plas/train/b.py": "from plas.train.a import x\n",
    # function-level imports
    "plas/train/lazy.py": "def f():\n    import json\n    from plas.utils import j\n",
    "plas/algo/bad.py": "import numpy\n\nfrom plas.train.runner import step\n",  # algo -> train and numpy
    "plas/data/up.py": "from plas.sweeps.x import y\n",  # data -> a higher layer
    "plas/sweeps/__init__.py": "",
    "plas/sweeps/x.py": "from plas.bench.__main__ import y\n",  # the benchmark imported
    "plas/new/__init__.py": "",
    "plas/envs/odd.py": "import plas.new\n",  # a package without a layer
    "analysis/bad.py": "from plas.train.runner import step\n",  # analysis -> the runner
    "plas/utils2.py": "import analysis.runs\n",  # plas -> analysis
}


def test_checker_passes_a_clean_tree(tmp_path):
    _write(tmp_path, CLEAN)
    modules, edges, problems = check(tmp_path)
    assert problems == []
    assert "plas.algo.core" in edges["plas.algo"] and "plas.config" in edges["plas.algo.core"]
    assert "plas.train.runner" in edges["hydra_plugins.p.plugin"]


def test_checker_finds_each_kind_of_violation(tmp_path):
    _write(tmp_path, {**CLEAN, **BROKEN})
    problems = check(tmp_path)[2]
    expected = [
        "circle: plas.train.a <-> plas.train.b",
        "plas/train/lazy.py:2: plas.train.lazy imports json inside a function",
        "plas/train/lazy.py:3: plas.train.lazy imports plas.utils.j inside a function",
        "plas/algo/bad.py:1: plas.algo.bad imports numpy: plas.algo imports only torch",
        "plas/algo/bad.py:3: plas.algo.bad imports plas.train.runner.step: plas.algo imports only plas.algo",
        "plas/data/up.py:1: plas.data.up imports plas.sweeps.x.y: layer 2 imports layer 5",
        "plas/sweeps/x.py:1: plas.sweeps.x imports plas.bench.__main__.y: nothing imports the benchmark",
        "plas/envs/odd.py:1: plas.envs.odd imports plas.new: plas.new has no layer",
        "analysis/bad.py:1: analysis.bad imports plas.train.runner.step: analysis imports only",
        "plas/utils2.py:1: plas.utils2 imports analysis.runs: nothing but analysis imports analysis",
    ]
    for text in expected:
        assert any(p.startswith(text) for p in problems), (text, problems)
    assert len(problems) == len(expected), problems
