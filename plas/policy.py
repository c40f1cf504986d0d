"""A trained policy as one self-contained file (a run's `policy.pt`): written at the end of every completed
run, loaded with `load_policy(path)` into an object whose `act(obs)` maps numpy observations to actions, and
exported as a TorchScript or ONNX module that needs neither plas nor Python's pickle to run.

The file is a dict of tensors, numbers, strings, lists and dicts only, so `torch.load(weights_only=True)`
reads it and nothing in it is code: the networks are rebuilt from `plas.algo.networks` with the sizes it
records. It carries plas's checksum (plas.files), checked before it is read."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from plas.algo.networks import CVAE, LatentActor, LatentPolicy, Perturbation, freeze
from plas.envs.registry import make
from plas.envs.spaces import obs_layout
from plas.files import DamagedFile, UnsafeFile, load_torch, save_torch
from plas.train.run_dir import POLICY
from plas.utils import resolve_device

FORMAT, VERSION = "plas-policy", 1
# Besides the weights: what acting needs (sizes, bounds), what evaluating as the run did needs, and the
# identity
# of the run (docs/OUTPUTS.md).
REQUIRED = ("obs_dim", "action_dim", "latent_dim", "max_action", "max_latent_action", "epsilon",
            "actor_hidden", "decoder_hidden", "perturbation_hidden", "obs_layout", "actor", "decoder",
            "perturbation")


class PolicyFileError(ValueError):
    """A file that is not a readable plas policy file (one line naming the file)."""


def hidden_sizes(module: nn.Module) -> list[int]:
    """The hidden widths of a ReLU MLP made by `plas.algo.networks.mlp`."""
    return [m.out_features for m in module.modules() if isinstance(m, nn.Linear)][:-1]


def observation_layout(env_id: str | None, obs_dim: int) -> list[dict]:
    """[{"key", "shape"}] of the observation's leaves in the order they are flattened (`plas.envs.spaces`):
    the env's dict keys where it has some, else one leaf `obs` of the flat size."""
    if not env_id:
        return [{"key": "obs", "shape": [obs_dim]}]
    env = make(env_id, flatten=False)
    try:
        return [{"key": key, "shape": list(shape)} for key, shape in obs_layout(env.observation_space)]
    finally:
        env.close()


def _weights(module: nn.Module | None, prefix: str = "") -> dict[str, torch.Tensor] | None:
    """Own-storage CPU copies (a batched member's weights are views into the stacked model's)."""
    if module is None:
        return None
    return {k[len(prefix):]: v.detach().cpu().clone() for k, v in module.state_dict().items()
            if k.startswith(prefix)}


def save_policy(path: Path, policy: LatentPolicy, **run: object) -> None:
    """Write `policy` (actor, the CVAE's decoder, perturbation layer) with its sizes and bounds, plus `run`:
    plain values describing the run (env id, dataset, settings digest, provenance, ...)."""
    cvae, actor, pert = policy.cvae, policy.actor, policy.perturbation
    obs_dim = actor.net[0].in_features
    record = {
        "format": FORMAT, "version": VERSION,
        "obs_dim": obs_dim, "action_dim": cvae.decoder[-1].out_features, "latent_dim": cvae.latent_dim,
        "max_action": cvae.max_action, "max_latent_action": actor.max_latent_action,
        "epsilon": 0.0 if pert is None else pert.epsilon,
        "actor_hidden": hidden_sizes(actor.net), "decoder_hidden": hidden_sizes(cvae.decoder),
        "perturbation_hidden": None if pert is None else hidden_sizes(pert.net),
        "obs_layout": observation_layout(run.get("env_id"), obs_dim),
        "actor": _weights(actor), "decoder": _weights(cvae, "decoder."), "perturbation": _weights(pert),
        **run,
    }
    save_torch(record, path)


def read_record(path: Path) -> dict:
    """The checked dict of a policy file, or of `RUN_DIR/policy.pt`; PolicyFileError otherwise."""
    path = Path(path)
    if path.is_dir():
        path = path / POLICY
    if not path.is_file():
        raise PolicyFileError(f"{path}: no such policy file (a completed run writes RUN_DIR/{POLICY})")
    try:
        record, _ = load_torch(path, "cpu")
    except UnsafeFile:  # anything but plain data: refused, never executed
        raise PolicyFileError(f"{path}: refused, it holds more than weights and plain values (loading it "
                              "could run code named inside it)") from None
    except DamagedFile as e:  # empty, truncated, not a torch file, or changed since it was written
        raise PolicyFileError(str(e)) from None
    except OSError as e:
        raise PolicyFileError(f"{path}: cannot be read ({e.strerror or e})") from None
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise PolicyFileError(f"{path}: not a plas policy file (no format '{FORMAT}')")
    if record.get("version") != VERSION:
        raise PolicyFileError(f"{path}: policy file version {record.get('version')}, this plas reads "
                              f"{VERSION}")
    missing = [k for k in REQUIRED if k not in record]
    if missing:
        raise PolicyFileError(f"{path}: policy file lacks {', '.join(missing)}")
    record["path"] = str(path)
    return record


def _load(module: nn.Module, weights: dict, what: str, path: str) -> None:
    try:
        module.load_state_dict(weights, strict=True, assign=True)
    except RuntimeError as e:  # missing, unexpected or mis-shaped tensors
        raise PolicyFileError(f"{path}: the {what} weights do not fit the sizes it records "
                              f"({' '.join(str(e).split())[:300]})") from None


def build(record: dict, device: torch.device) -> LatentPolicy:
    """The policy network from a checked record, its weights on `device` (the CVAE's encoder, which acting
    does not use, is not in the file and not built)."""
    path = record["path"]
    weights = {name: {k: v.to(device) for k, v in (record[name] or {}).items()}
               for name in ("actor", "decoder", "perturbation")}
    with torch.device("meta"):  # shapes only: no random initialisation, no draw from the caller's RNG
        obs_dim, act_dim = int(record["obs_dim"]), int(record["action_dim"])
        cvae = CVAE(obs_dim, act_dim, int(record["latent_dim"]), list(record["decoder_hidden"]),
                    float(record["max_action"]))
        actor = LatentActor(obs_dim, int(record["latent_dim"]), list(record["actor_hidden"]),
                            float(record["max_latent_action"]))
        pert = None
        if record["perturbation"] is not None:
            pert = Perturbation(obs_dim, act_dim, list(record["perturbation_hidden"]),
                                float(record["epsilon"]), float(record["max_action"]))
    del cvae.encoder, cvae.mean, cvae.log_std
    _load(cvae.decoder, weights["decoder"], "decoder", path)
    _load(actor, weights["actor"], "actor", path)
    if pert is not None:
        _load(pert, weights["perturbation"], "perturbation", path)
    return freeze(LatentPolicy(actor, freeze(cvae), pert))


class Exported(nn.Module):
    """The policy with the decoder as a registered submodule, so that tracing keeps its weights as
    parameters."""

    def __init__(self, policy: LatentPolicy):
        super().__init__()
        self.policy, self.decoder = policy, policy.cvae

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy(obs)


class Policy:
    """A loaded policy: `act(obs)` for numpy observations (one, or a batch along the first axis; flat vectors,
    or dicts laid out as `obs_layout` says), `module` the torch network (a batch of float32 tensors ->
    actions), `info` everything else the file records (env id, dataset, settings digest, provenance, ...)."""

    def __init__(self, record: dict, device: torch.device | str = "cpu"):
        self.device = resolve_device(str(device))
        self.module = build(record, self.device)
        self.info = {k: v for k, v in record.items() if k not in ("actor", "decoder", "perturbation")}
        self.obs_dim, self.action_dim = int(record["obs_dim"]), int(record["action_dim"])
        self.layout = [(leaf["key"], tuple(leaf["shape"])) for leaf in record["obs_layout"]]

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return self.module(obs)

    def flatten(self, obs) -> tuple[np.ndarray, bool]:
        """(n, obs_dim) float32 and whether `obs` was a single observation."""
        if isinstance(obs, dict):
            leaves = []
            for key, shape in self.layout:
                value = obs
                for part in key.split("/"):
                    if not isinstance(value, dict) or part not in value:
                        raise KeyError(f"observation lacks key '{key}' of the policy's layout")
                    value = value[part]
                leaves.append((np.asarray(value, dtype=np.float32), shape))
            single = leaves[0][0].ndim == len(leaves[0][1])
            flat = np.concatenate([a.reshape(1 if single else len(a), -1) for a, _ in leaves], axis=1)
        else:
            flat = np.asarray(obs, dtype=np.float32)
            single = flat.ndim == 1
            flat = flat.reshape(1, -1) if single else flat.reshape(len(flat), -1)
        if flat.shape[1] != self.obs_dim:
            raise ValueError(f"observations of size {flat.shape[1]}, the policy takes {self.obs_dim}")
        return flat, single

    def act(self, obs) -> np.ndarray:
        """The deterministic action(s) for numpy observation(s): (action_dim,) for one, (n, action_dim) for
        n."""
        flat, single = self.flatten(obs)
        with torch.inference_mode():
            actions = self.module(torch.as_tensor(flat, device=self.device)).cpu().numpy()
        return actions[0] if single else actions

    def example(self, n: int = 4) -> torch.Tensor:
        return torch.zeros(n, self.obs_dim, device=self.device)

    def export_torchscript(self, path: Path) -> None:
        """A TorchScript module: `torch.jit.load(path)(obs_batch)` -> actions, without plas."""
        with torch.no_grad():
            traced = torch.jit.trace(Exported(self.module).eval(), self.example(), check_trace=False)
        traced.save(str(path))

    def export_onnx(self, path: Path) -> None:
        """An ONNX graph with input `obs` (batch, obs_dim) and output `action` (batch, action_dim), the batch
        axis dynamic (needs the `onnx` package: the export extra)."""
        batch = torch.export.Dim("batch", min=1)
        onnx_log = logging.getLogger("torch.onnx")
        level = onnx_log.level
        # (its notes on operators this graph does not use: torchvision's, ...)
        onnx_log.setLevel(logging.ERROR)
        try:
            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore", FutureWarning)
                torch.onnx.export(Exported(self.module).eval(), (self.example(),), str(path),
                                  input_names=["obs"], output_names=["action"], dynamic_shapes=({0: batch},),
                                  dynamo=True, external_data=False, verbose=False)
        finally:
            onnx_log.setLevel(level)


def load_policy(path: str | Path, device: torch.device | str = "cpu") -> Policy:
    """The policy in a policy file (or RUN_DIR/policy.pt) on `device` (`cpu`, `cuda`, `cuda:1`, or `auto`:
    CUDA where there is one); PolicyFileError for anything else, including a file holding pickled objects
    (read with torch.load(weights_only=True))."""
    return Policy(read_record(Path(path)), device)
