"""Several processes with torch.distributed, launched by torchrun (gloo on the CPU, nccl on the
GPU); plain runs are a world of one and never touch torch.distributed.

    torchrun --nproc_per_node=2 -m mcrender reference SCENE --spp 65536
    torchrun --nnodes=2 --node_rank=0 --master_addr=HOST --master_port=29500 --nproc_per_node=4 \\
        -m mcrender study CONFIG

The work is split by index (chunks of a reference, cells of a study); ranks exchange files in
the shared cache folder and small Python objects, never images through the process group.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, List


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1

    @property
    def distributed(self) -> bool:
        return self.size > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    def share(self, items: list) -> list:
        """This rank's share of a work list: every size-th item from its rank on (the list is
        ordered longest first where it matters, so the ranks' loads stay balanced)."""
        return items[self.rank::self.size]


def world(device="cpu") -> World:
    """The process group of this run: initialised once from torchrun's environment
    (RANK, WORLD_SIZE, MASTER_ADDR, ...); a world of one without it."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return World()
    import torch.distributed as dist
    if not dist.is_initialized():
        backend = "nccl" if str(device).startswith("cuda") else "gloo"
        dist.init_process_group(backend)
    return World(dist.get_rank(), dist.get_world_size())


def barrier(w: World) -> None:
    if w.distributed:
        import torch.distributed as dist
        dist.barrier()


def all_gather(w: World, obj: Any) -> List[Any]:
    """[obj of rank 0, obj of rank 1, ...] on every rank (small picklable objects)."""
    if not w.distributed:
        return [obj]
    import torch.distributed as dist
    out = [None] * w.size
    dist.all_gather_object(out, obj)
    return out
