"""Training on several processes: torch.distributed's DDP, gloo on CPU and nccl on CUDA.

The global batch and the learning-rate schedule are the run's whatever the number of ranks:
each rank takes every N-th sample of each global batch (sorted, so it reads its part of the
memory-mapped shards and nothing else), its loss is the sum over its samples divided by the
global batch and multiplied by N, so DDP's mean of the ranks' gradients is the gradient of the
global batch's mean loss, and BatchNorm normalises by the global batch's statistics
(:class:`GlobalBatchNorm`: torch's SyncBatchNorm runs on GPUs only). One process, N ranks on
one host (``control train --nproc N``) or ranks started by ``torchrun`` on several hosts: the
same arithmetic, so the same run to float rounding.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable
from contextlib import contextmanager
from typing import NamedTuple

import torch
import torch.distributed as dist
from torch import nn


class Ranks(NamedTuple):
    """This process's place among the training processes."""

    rank: int
    world: int

    @property
    def writer(self) -> bool:
        """Whether this rank writes the checkpoints and reports progress (rank 0)."""
        return self.rank == 0


SINGLE = Ranks(0, 1)


def current() -> Ranks:
    """The ranks of the initialised process group, or one rank when there is none."""
    if dist.is_available() and dist.is_initialized():
        return Ranks(dist.get_rank(), dist.get_world_size())
    return SINGLE


class _SumOverRanks(torch.autograd.Function):
    """all_reduce(SUM) with its gradient: a sum's adjoint is the sum of the ranks' gradients."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        x = x.clone()
        dist.all_reduce(x)
        return x

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        grad = grad.clone()
        dist.all_reduce(grad)
        return grad


def sum_over_ranks(x: torch.Tensor) -> torch.Tensor:
    """The sum of ``x`` over every rank, differentiable."""
    return _SumOverRanks.apply(x)


class GlobalBatchNorm(nn.BatchNorm2d):
    """BatchNorm2d whose training statistics are those of every rank's batch together.

    Two all-reduces per layer (the sum, then the squared deviations from the global mean), both
    differentiable, so each rank's gradient carries what its samples did to the other ranks'
    normalisation, as one process over the whole batch computes it. Parameters and buffers
    keep BatchNorm2d's names: checkpoints load either way.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalise ``x`` (B, C, H, W); plain BatchNorm2d when evaluating or on one rank."""
        if not self.training or current().world == 1:
            return super().forward(x)
        x = x.float()  # under bfloat16 autocast too: the statistics in float32, as F.batch_norm
        per_channel = x.shape[0] * x.shape[2] * x.shape[3]
        count = sum_over_ranks(torch.tensor([float(per_channel)], device=x.device))
        mean = sum_over_ranks(x.sum((0, 2, 3))) / count
        centred = x - mean.view(1, -1, 1, 1)
        var = sum_over_ranks((centred * centred).sum((0, 2, 3))) / count
        with torch.no_grad():
            assert self.running_mean is not None and self.running_var is not None
            self.num_batches_tracked.add_(1)
            m = self.momentum if self.momentum is not None else 0.1
            self.running_mean.mul_(1 - m).add_(mean.detach(), alpha=m)
            unbiased = var.detach() * count / (count - 1).clamp(min=1)
            self.running_var.mul_(1 - m).add_(unbiased, alpha=m)
        scale = torch.rsqrt(var + self.eps).view(1, -1, 1, 1)
        return centred * scale * self.weight.view(1, -1, 1, 1) + self.bias.view(1, -1, 1, 1)


def global_batchnorm(module: nn.Module) -> nn.Module:
    """``module`` with every BatchNorm2d normalising over all ranks' batches (in place).

    On CUDA torch's SyncBatchNorm does it; on CPU :class:`GlobalBatchNorm`, which takes over
    the layer's parameters and buffers.
    """
    if next(module.parameters()).is_cuda:
        return nn.SyncBatchNorm.convert_sync_batchnorm(module)
    for parent in list(module.modules()):
        for name, child in parent.named_children():
            if type(child) is nn.BatchNorm2d:
                bn = GlobalBatchNorm(child.num_features, child.eps, child.momentum)
                bn.load_state_dict(child.state_dict())
                setattr(parent, name, bn)
    return module


def my_share(index: torch.Tensor | list, ranks: Ranks):
    """This rank's samples of a global batch: every ``world``-th from its own."""
    return index[ranks.rank :: ranks.world]


def unused_port() -> int:
    """A free TCP port on the loopback interface, for a local process group's rendezvous."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def process_group(rank: int, world: int, device: str):
    """Join the group of ``world`` ranks (the rendezvous in MASTER_ADDR / MASTER_PORT)."""
    dist.init_process_group("nccl" if device == "cuda" else "gloo", rank=rank, world_size=world)
    try:
        yield Ranks(rank, world)
    finally:
        dist.destroy_process_group()


def _rank_main(rank: int, world: int, device: str, job: Callable[[], None]) -> None:
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // world))
    with process_group(rank, world, device):
        job()


def spawn(job: Callable[[], None], world: int, device: str = "cpu") -> None:
    """Run ``job`` in ``world`` new processes of one process group on this host.

    ``job`` must be picklable (a module-level function or a functools.partial of one).
    """
    os.environ.setdefault("MASTER_ADDR", "127.0.0.1")
    os.environ["MASTER_PORT"] = str(unused_port())
    torch.multiprocessing.spawn(_rank_main, args=(world, device, job), nprocs=world, join=True)


def from_environment(device: str = "cpu"):
    """The process group torchrun describes (RANK, WORLD_SIZE, MASTER_ADDR, ...), or None."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return None
    return process_group(int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"]), device)
