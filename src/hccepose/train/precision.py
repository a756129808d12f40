"""Numeric precision and the optimiser of training: mixed precision (float16 autocast on CUDA, bfloat16 on a
CPU with native bfloat16 units) and Adam with the fused kernel where PyTorch has one.
``benchmarks/train_speed.py`` measures what each choice is worth on a given machine."""

from __future__ import annotations

import contextlib
from collections.abc import Iterable
from typing import Any

import torch


def adam_optimizer(params: Iterable[Any], lr: float, device: torch.device) -> torch.optim.Adam:
    """Adam as training uses it: the fused kernel where PyTorch has one (CPU and CUDA), else the per-tensor loop
    (``benchmarks/train_speed.py`` reports both step times)."""
    return torch.optim.Adam(params, lr=lr, fused=device.type in ("cpu", "cuda"))


def cpu_has_fast_bf16() -> bool:
    """Whether this CPU multiplies bfloat16 natively (AMX tiles or AVX512-BF16), so that bfloat16 autocast
    speeds training up (``benchmarks/train_speed.py`` measures by how much); other CPUs have no bfloat16 matrix
    units, and their runs stay in float32."""
    probes = [getattr(torch.cpu, name, None) for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")]
    try:
        return any(bool(probe()) for probe in probes if probe is not None)
    except (RuntimeError, AttributeError):  # private torch probes: absent or failing means no
        return False


def amp_enabled(amp: bool, device: torch.device) -> bool:
    """Mixed precision for a run that asks for it (``amp``): on CUDA (float16), or on a CPU with fast bfloat16."""
    return amp and (device.type == "cuda" or (device.type == "cpu" and cpu_has_fast_bf16()))


def autocast_context(device: torch.device, amp: bool) -> contextlib.AbstractContextManager:
    """float16 autocast on CUDA, bfloat16 on a CPU (the loss is computed in float32 outside)."""
    if amp and device.type in ("cuda", "cpu"):
        return torch.autocast(device.type, dtype=torch.float16 if device.type == "cuda" else torch.bfloat16)
    return contextlib.nullcontext()
