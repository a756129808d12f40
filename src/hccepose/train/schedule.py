"""The learning-rate schedule and the run's progress (steps, or the time budget when that is further on)."""

from __future__ import annotations

import math

import torch

from hccepose.config import TrainConfig
from hccepose.train.distributed import DistContext, all_max


def lr_factor(cfg: TrainConfig, step: int, progress: float) -> float:
    """The learning-rate multiplier at ``step`` (0-based) with the run ``progress`` in [0, 1] done.

    Linear warm-up over ``warmup_steps``, times 1 (``constant``) or a cosine from 1 down to ``lr_final_factor``
    (``cosine``). ``progress`` is ``step / iterations`` or, for a time-budgeted run, the larger of that and the
    fraction of the budget this process has spent, so the decay ends when the run does (a resumed time-budgeted
    run starts its budget, and so its cosine, anew).
    """
    warm = min(1.0, (step + 1) / cfg.warmup_steps) if cfg.warmup_steps > 0 else 1.0
    if cfg.lr_schedule == "constant":
        return warm
    p = min(max(progress, 0.0), 1.0)
    return warm * (cfg.lr_final_factor + (1.0 - cfg.lr_final_factor) * 0.5 * (1.0 + math.cos(math.pi * p)))


def progress(step: int, elapsed_s: float, cfg: TrainConfig, ctx: DistContext, device: torch.device) -> float:
    """Fraction of the run done (steps, or the time budget when that is further on); the same on every rank
    (every rank must step with the same learning rate)."""
    p = step / cfg.iterations
    if cfg.minutes is not None:
        p = all_max(max(p, elapsed_s / (cfg.minutes * 60.0)), ctx, device)
    return p


def projected_total(step: int, steps_done: int, elapsed_s: float, cfg: TrainConfig) -> int:
    """The step count a time-budgeted run will reach at its current pace (so the progress bar's ETA is the
    budget's end, not that of ``iterations``)."""
    if steps_done <= 0 or elapsed_s <= 0:
        return cfg.iterations
    remaining_s = max(cfg.minutes * 60.0 - elapsed_s, 0.0)
    return int(min(cfg.iterations, step + remaining_s * steps_done / elapsed_s))


def over_budget(elapsed_s: float, cfg: TrainConfig) -> bool:
    """Whether a time-budgeted run has used its ``minutes`` (False without a budget)."""
    return cfg.minutes is not None and elapsed_s > cfg.minutes * 60.0
