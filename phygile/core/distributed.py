"""Data-parallel ranks as ``torchrun`` sets them (``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``; issue #13).

One process per GPU: every rank simulates its own envs (its own seed), rsl-rl all-reduces the gradients, and
rank 0 alone writes checkpoints, curves, the policy and the metrics. Without ``torchrun`` there is one rank.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Ranks:
    """This process's place in a ``torchrun`` job."""

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def device(self, device: str) -> str:
        """``device`` for this rank: a bare ``cuda`` becomes ``cuda:<local rank>`` (rsl-rl's rule); cpu stays."""
        return f"cuda:{self.local_rank}" if self.distributed and device == "cuda" else device

    @classmethod
    def from_env(cls) -> Ranks:
        world = int(os.getenv("WORLD_SIZE", "1"))
        rank, local = int(os.getenv("RANK", "0")), int(os.getenv("LOCAL_RANK", "0"))
        if world < 1 or not 0 <= rank < world or not 0 <= local < world:
            raise ValueError(f"torchrun environment: RANK {rank} / LOCAL_RANK {local} outside WORLD_SIZE {world}")
        return cls(rank, local, world)


def barrier() -> None:
    """Wait for every rank (a no-op without an initialized process group)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.barrier()
