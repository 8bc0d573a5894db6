"""Data parallelism under ``torchrun``: process group, parameter broadcast, gradient averaging.

Each process samples its own chunks (its rank is in the sampling seed), back-propagates, and the
gradients are averaged over processes before clipping and the optimiser step, so every process
takes the same step and the parameters stay identical. ``gloo`` on CPU, ``nccl`` on CUDA. Without
``torchrun`` (no ``WORLD_SIZE``) every call is a no-op.
"""

from __future__ import annotations

import os

import torch
import torch.distributed as dist


def world_size() -> int:
    return int(os.environ.get("WORLD_SIZE", "1"))


def rank() -> int:
    return int(os.environ.get("RANK", "0"))


def active() -> bool:
    return world_size() > 1 and dist.is_available() and dist.is_initialized()


def init(device: str = "cpu") -> None:
    """Join the process group torchrun describes (once)."""
    if world_size() > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
        if device.startswith("cuda"):
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))


def broadcast_parameters(net: torch.nn.Module) -> None:
    """Rank 0's parameters and buffers to every process."""
    if active():
        for t in list(net.parameters()) + list(net.buffers()):
            dist.broadcast(t.data, 0)


def average_gradients(net: torch.nn.Module) -> None:
    """Mean of every gradient over the processes (one flat all-reduce)."""
    if not active():
        return
    params = [p for p in net.parameters() if p.requires_grad]
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat)
    flat /= world_size()
    start = 0
    for p, g in zip(params, grads):
        n = g.numel()
        p.grad = flat[start:start + n].view_as(p).clone()
        start += n


def average_stats(stats: dict[str, float]) -> dict[str, float]:
    """Mean of scalar statistics over the processes (``points`` is summed per process, then averaged)."""
    if not active():
        return stats
    keys = sorted(stats)
    t = torch.tensor([float(stats[k]) for k in keys], dtype=torch.float64)
    dist.all_reduce(t)
    return {k: float(v) / world_size() for k, v in zip(keys, t)}


def agree_windows(n: int) -> int:
    """Rank 0's window count, on every process."""
    if not active():
        return n
    t = torch.tensor([n], dtype=torch.long)
    dist.broadcast(t, 0)
    return int(t)


def agree_flag(flag: bool) -> bool:
    """Rank 0's ``flag``, on every process: a decision taken by the clock (a checkpoint is due) must be
    the same on all of them, or one enters the checkpoint's collectives while another is in the next
    step's gradient averaging and both wait for ever."""
    if not active():
        return flag
    t = torch.tensor([int(bool(flag))], dtype=torch.long)
    dist.broadcast(t, 0)
    return bool(t)


def gather_floats(x: float) -> list[float]:
    """Every process's value of ``x``, in rank order (a one-element list without torchrun)."""
    if not active():
        return [x]
    out = [torch.zeros(1, dtype=torch.float64) for _ in range(world_size())]
    dist.all_gather(out, torch.tensor([x], dtype=torch.float64))
    return [float(t) for t in out]


def barrier() -> None:
    if active():
        dist.barrier()


def parameter_checksum(net: torch.nn.Module) -> float:
    """Sum of all parameters in float64 (to compare processes)."""
    return float(sum(p.detach().double().sum() for p in net.parameters()))


def finish() -> None:
    """Leave the process group (end of a torchrun job)."""
    if active():
        dist.destroy_process_group()
