"""Data-parallel ranks as ``torchrun`` sets them (``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``; issue #13).

One process per GPU: every rank draws its own data (the tracker: its own envs; the generator: its own batches)
from its own seed, the gradients are averaged over the ranks (rsl-rl's PPO does it for the tracker,
:func:`average_gradients` for the generator), and rank 0 alone writes checkpoints, curves, models and metrics.
Without ``torchrun`` there is one rank and every helper here is a no-op.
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


def init_process_group(ranks: Ranks, device: str) -> None:
    """Join the ``torchrun`` job once: NCCL for CUDA devices, gloo on the CPU (how CI tests it)."""
    if not ranks.distributed or torch.distributed.is_initialized():
        return
    backend = "nccl" if torch.device(device).type == "cuda" else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(ranks.local_rank)
    torch.distributed.init_process_group(backend=backend, rank=ranks.rank, world_size=ranks.world_size)


def broadcast_parameters(module: torch.nn.Module) -> None:
    """Every rank starts from rank 0's weights (and buffers)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        for t in [*module.parameters(), *module.buffers()]:
            torch.distributed.broadcast(t.data, src=0)


def average_gradients(params: list[torch.nn.Parameter]) -> None:
    """Replace each gradient by its mean over the ranks (one flat all-reduce; a missing gradient counts as 0)."""
    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return
    world = torch.distributed.get_world_size()
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([g.reshape(-1) for g in grads])
    torch.distributed.all_reduce(flat)
    flat /= world
    offset = 0
    for p, g in zip(params, grads, strict=True):
        n = g.numel()
        p.grad = flat[offset:offset + n].view_as(p).clone()
        offset += n


def barrier() -> None:
    """Wait for every rank (a no-op without an initialized process group)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.barrier()
