"""Distributed set-up for training under ``torchrun``: the process group, the device of each rank, the tiny
all-reduces that keep ranks in step, and every rank's RNG state (so that a resumed DDP run continues each
rank's stream). Outside torchrun (``WORLD_SIZE`` unset or 1) everything here is a no-op."""

from __future__ import annotations

import contextlib
import os
import random
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

from hccepose.core import devices


@dataclass
class DistContext:
    """This process's place in the job: rank, world size, local rank (its GPU), whether it made the group."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0
    owns_group: bool = False

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device_name: str) -> DistContext:
    """Join the process group torchrun describes in the environment (WORLD_SIZE > 1); no-op otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext()
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    owns = False
    if not dist.is_initialized():
        use_cuda = device_name.startswith("cuda") or (device_name == "auto" and torch.cuda.is_available())
        if use_cuda:
            torch.cuda.set_device(local_rank)
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
        owns = True
    return DistContext(rank=dist.get_rank(), world=dist.get_world_size(), local_rank=local_rank, owns_group=owns)


def close_distributed(ctx: DistContext) -> None:
    """Destroy the process group when :func:`init_distributed` made it."""
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """"auto" -> CUDA when available (this rank's GPU under DDP), else CPU; as a torch.device
    (:func:`hccepose.core.devices.resolve_device`)."""
    return torch.device(devices.resolve_device(name, local_rank))


def all_true(flag: bool, ctx: DistContext, device: torch.device) -> bool:
    """True when flag holds on every rank (one tiny all-reduce under DDP)."""
    if not ctx.enabled:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MIN)
    return bool(t.item() > 0.5)


def all_max(value: float, ctx: DistContext, device: torch.device) -> float:
    """The largest ``value`` over the ranks (float64; ``value`` itself without DDP)."""
    if not ctx.enabled:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return float(t.item())


def barrier(ctx: DistContext) -> None:
    """Wait for every rank (no-op without DDP)."""
    if ctx.enabled:
        dist.barrier()


def rng_state() -> dict[str, Any]:
    """This process's torch (CPU, and CUDA when present) and Python RNG states."""
    state = {"torch": torch.get_rng_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore a :func:`rng_state` (its CUDA part only where this machine has the same GPUs)."""
    torch.set_rng_state(state["torch"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        with contextlib.suppress(RuntimeError, IndexError):
            torch.cuda.set_rng_state_all(state["cuda"])


def gather_rng_states(ctx: DistContext, gather: bool = True) -> list[dict[str, Any]]:
    """Every rank's :func:`rng_state`, in rank order (collective under DDP: every rank must call it), or only
    this rank's when ``gather`` is False."""
    states = [rng_state()]
    if ctx.enabled and gather:
        gathered: list[Any] = [None] * ctx.world
        dist.all_gather_object(gathered, states[0])
        states = gathered
    return states


def restore_rng_state(states: list[dict[str, Any]], ctx: DistContext) -> None:
    """Restore this rank's entry of a checkpoint's RNG states (rank 0's when the run had fewer ranks)."""
    set_rng_state(states[ctx.rank] if ctx.rank < len(states) else states[0])
