"""The learning-rate schedule and the run's progress, on one clock: steps, or the time budget when the run has
one (whichever is further on), for the warm-up and the decay alike.

The functions read a config's ``optim`` section (:class:`hccepose.train.config.OptimSettings`: ``iterations``,
``minutes``, ``lr_schedule``, ``warmup``, ``lr_final_factor``), or any object with those fields. Importing this
module does not import torch (the settings take :data:`LR_SCHEDULES` from here).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    import torch

    from hccepose.train.distributed import DistContext

#: the learning-rate schedules :func:`lr_factor` knows
LR_SCHEDULES = ("constant", "cosine")


class Schedule(Protocol):
    iterations: int
    minutes: float | None
    lr_schedule: str
    warmup: float
    lr_final_factor: float


def lr_factor(optim: Schedule, step: int, progress: float) -> float:
    """The learning-rate multiplier at ``step`` (0-based) with the run ``progress`` in [0, 1] done.

    A linear warm-up over the first ``warmup`` share of the run, times 1 (``constant``) or a cosine from 1 down
    to ``lr_final_factor`` (``cosine``). Both run on the same clock: ``progress`` is ``step / iterations`` or,
    for a time-budgeted run, the larger of that and the fraction of the budget this process has spent, so a
    slow machine warms up over the same share of its run as a fast one and the decay ends when the run does
    (a resumed time-budgeted run starts its budget, and so its schedule, anew). Without a budget, step k's
    warm-up factor is (k + 1) / (warmup * iterations).
    """
    warm = 1.0
    if optim.warmup > 0:
        done = (step + 1) / optim.iterations if optim.minutes is None else max(progress, (step + 1) / optim.iterations)
        warm = min(1.0, done / optim.warmup)
    if optim.lr_schedule == "constant":
        return warm
    p = min(max(progress, 0.0), 1.0)
    floor = optim.lr_final_factor
    return warm * (floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * p)))


def progress(step: int, elapsed_s: float, optim: Schedule, ctx: DistContext, device: torch.device) -> float:
    """Fraction of the run done (steps, or the time budget when that is further on); the same on every rank
    (every rank must step with the same learning rate)."""
    from hccepose.train.distributed import all_max

    p = step / optim.iterations
    if optim.minutes is not None:
        p = all_max(max(p, elapsed_s / (optim.minutes * 60.0)), ctx, device)
    return p


def projected_total(step: int, steps_done: int, elapsed_s: float, optim: Schedule) -> int:
    """The step count a time-budgeted run will reach at its current pace (an estimate: the progress bar keeps
    ``iterations`` as its total and shows the budget beside it)."""
    if steps_done <= 0 or elapsed_s <= 0 or optim.minutes is None:
        return optim.iterations
    remaining_s = max(optim.minutes * 60.0 - elapsed_s, 0.0)
    return int(min(optim.iterations, step + remaining_s * steps_done / elapsed_s))


def over_budget(elapsed_s: float, optim: Schedule) -> bool:
    """Whether a time-budgeted run has used its ``minutes`` (False without a budget)."""
    return optim.minutes is not None and elapsed_s > optim.minutes * 60.0
