"""torchrun set-up shared by the training stages: RANK / LOCAL_RANK / WORLD_SIZE as in nanoGPT's ``train.py``,
gloo on CPU and nccl on CUDA, single-process when WORLD_SIZE is unset."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistInfo:
    """Where this process sits in the (torchrun) job."""

    rank: int
    local_rank: int
    world_size: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def setup_distributed(device: str | torch.device | None = None) -> tuple[DistInfo, bool]:
    """Read torchrun's RANK / LOCAL_RANK / WORLD_SIZE and join the process group (nccl on CUDA, gloo on CPU) when
    WORLD_SIZE > 1; a group the caller already made is reused. Returns the info and whether this call made the
    group (then the caller destroys it). ``device`` defaults to ``cuda:LOCAL_RANK`` if CUDA is available, else CPU.
    """
    local_rank = int(os.environ.get("LOCAL_RANK", 0))
    if device is None:
        device = f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu"
    device = torch.device(device)
    if dist.is_available() and dist.is_initialized():
        return DistInfo(dist.get_rank(), local_rank, dist.get_world_size(), device), False
    world = int(os.environ.get("WORLD_SIZE", 1))
    rank = int(os.environ.get("RANK", 0))
    created = False
    if world > 1:
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        created = True
    return DistInfo(rank, local_rank, world, device), created


def mean_over_ranks(value: torch.Tensor, world_size: int) -> float:
    """The mean of a scalar tensor over ranks (a collective when world_size > 1)."""
    if world_size > 1:
        value = value.clone()
        dist.all_reduce(value)
        value /= world_size
    return value.item()
