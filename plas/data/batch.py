"""The training batch type and the dataset as one tensor on the training device (a batch is one index
draw)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from plas.data.transitions import Transitions


class Batch(NamedTuple):
    state: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor  # (B, 1)
    next_state: torch.Tensor
    not_done: torch.Tensor  # (B, 1)


class TensorBuffer:
    """The whole dataset as one (N, width) tensor on the training device; a batch is one index draw."""

    def __init__(self, table: torch.Tensor, obs_dim: int, action_dim: int, seed: int):
        self.table = table
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.device = table.device
        self.generator = torch.Generator(device=table.device).manual_seed(seed)
        o, a = obs_dim, action_dim
        self._splits = (o, a, 1, o, 1)

    @classmethod
    def from_arrays(cls, obs, actions, rewards, next_obs, terminals, *, device, seed: int) -> TensorBuffer:
        cols = [torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x, dtype=torch.float32)
                for x in (obs, actions, rewards, next_obs, terminals)]
        cols[2], cols[4] = cols[2].reshape(-1, 1), 1.0 - cols[4].reshape(-1, 1)  # store not_done
        table = torch.cat(cols, dim=1).to(device)
        return cls(table, cols[0].shape[1], cols[1].shape[1], seed)

    @classmethod
    def from_transitions(cls, t: Transitions, *, device, seed: int) -> TensorBuffer:
        return cls.from_arrays(t.observations, t.actions, t.rewards, t.next_observations, t.terminals,
                               device=device, seed=seed)

    def __len__(self) -> int:
        return self.table.shape[0]

    def sample(self, batch_size: int) -> Batch:
        idx = torch.randint(0, self.table.shape[0], (batch_size,), device=self.device,
                            generator=self.generator)
        return Batch(*torch.split(self.table.index_select(0, idx), self._splits, dim=1))

    def sample_members(self, generators: list[torch.Generator], batch_size: int) -> Batch:
        """(K, B, dim) batches: member k's is exactly what `sample` would draw with generator k; one
        gather."""
        n = len(self)
        idx = torch.cat([torch.randint(0, n, (batch_size,), device=self.device, generator=g)
                         for g in generators])
        rows = self.table.index_select(0, idx).view(len(generators), batch_size, -1)
        return Batch(*torch.split(rows, self._splits, dim=2))
