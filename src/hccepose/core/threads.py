"""CPU threads of torch's kernels, and a governor that keeps a loop fast on a
busy machine.

Why a governor: torch's OpenMP threads wait for each other at every parallel region. On an idle machine two
threads on two cores are much faster than one; when other processes compete for the cores, one of the
threads is descheduled at every barrier and a run with all cores' threads collapses to a small fraction of
the speed that one thread keeps (``benchmarks/train_speed.py``'s ``contention`` block measures both). No
fixed count is right for both cases, so :class:`ThreadGovernor` measures the loop's rate with each candidate
count and keeps the faster one, probing the other again from time to time and at once when the rate drops.

The thread count changes the order of floating-point reductions in the network's backward pass, so a run
whose count changes with the machine's load is not bit-for-bit repeatable across loads; a fixed count
(``--threads N``) is.

Why passive waiting (:func:`prefer_passive_waiting`): by default torch's OpenMP threads (libgomp) spin for a
while at each barrier before they sleep. With another program on the cores the spinning thread takes the core
that the descheduled one needs, and a fixed two-thread run falls to about a third of its idle speed; with
``OMP_WAIT_POLICY=PASSIVE`` a waiting thread sleeps at once, the run keeps over half of its idle speed, its
numbers stay bit-identical and its idle speed does not change (``benchmarks/demo_threads.py``). The variable
is read once, when the OpenMP runtime starts, so it must be set before torch is imported.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable

from hccepose.core.errors import ConfigError

log = logging.getLogger(__name__)

#: The value of the ``threads`` setting that lets the governor choose.
AUTO = "auto"


#: the OpenMP setting of :func:`prefer_passive_waiting`
WAIT_POLICY_VARIABLE, WAIT_POLICY = "OMP_WAIT_POLICY", "PASSIVE"


def prefer_passive_waiting() -> bool:
    """Set ``OMP_WAIT_POLICY=PASSIVE`` for this process and the processes it starts, unless the user set the
    variable or torch is already imported (then it would not take effect). Returns whether passive waiting is in
    effect."""
    current = os.environ.get(WAIT_POLICY_VARIABLE)
    if current is None and "torch" not in sys.modules:
        os.environ[WAIT_POLICY_VARIABLE] = WAIT_POLICY
        return True
    return (current or "").strip().upper() == WAIT_POLICY


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return max(1, os.cpu_count() or 1)


def parse_threads(value: str | int | None, field: str = "threads") -> int | None:
    """``"auto"`` or None -> None (the governor decides); a positive integer -> that count; else ConfigError
    naming the setting ``field``."""
    if value is None or (isinstance(value, str) and value.strip().lower() == AUTO):
        return None
    try:
        n = int(value)
    except (TypeError, ValueError):
        raise ConfigError(f"must be 'auto' or a positive integer, got {value!r}", field=field) from None
    if n < 1 or (isinstance(value, float) and not float(value).is_integer()):
        raise ConfigError(f"must be 'auto' or a positive integer, got {value!r}", field=field)
    return n


def set_threads(n: int) -> int:
    """Make torch (intra-op, where the time goes) use ``n`` threads; returns n. OpenCV and numba are left alone:
    the numba kernels are serial, and both ``cv2.setNumThreads`` and starting numba's OpenMP pool deadlock in a
    forked process (a DDP rank, a data-loading worker) whose parent already ran their threads."""
    import torch

    n = max(1, int(n))
    torch.set_num_threads(n)
    return n


class ThreadGovernor:
    """Chooses the thread count of a loop of similar steps (training steps, images) by measuring it.

    ``fixed``: a count to hold (no measuring, apply it once). Otherwise the candidates are all usable cores and
    one thread; the loop calls :meth:`step_done` after each step. Every ``window_s`` seconds the rate of the
    current count is recorded; the governor then probes the other count when it has no recent figure (older
    than ``reprobe_s``) or when the current rate fell below ``drop`` times the best this count has reached,
    and otherwise keeps the faster of the two figures. A rate below ``warn_below`` times that of the first
    window logs one warning (the machine is busy). ``apply`` and ``clock`` are injectable for tests.
    """

    def __init__(self, fixed: int | None = None, cores: int | None = None, window_s: float = 10.0,
                 reprobe_s: float = 180.0, drop: float = 0.6, warn_below: float = 0.5,
                 apply: Callable[[int], int] = set_threads, clock: Callable[[], float] = time.monotonic) -> None:
        self.apply, self.clock = apply, clock
        self.window_s, self.reprobe_s, self.drop, self.warn_below = window_s, reprobe_s, drop, warn_below
        cores = usable_cores() if cores is None else int(cores)
        self.fixed = fixed
        self.candidates = [fixed] if fixed is not None else sorted({cores, 1}, reverse=True)
        self.threads = self.candidates[0]
        self.rates: dict[int, tuple[float, float]] = {}  # threads -> (steps/s, when measured)
        self.peaks: dict[int, float] = {}
        self.first_rate: float | None = None
        self.warned = False
        self.switches = 0
        self._warm = False  # the first window (start-up, kernel compilation) is not measured
        self.apply(self.threads)
        self._start, self._steps = self.clock(), 0

    @property
    def adaptive(self) -> bool:
        return len(self.candidates) > 1

    def step_done(self, steps: int = 1) -> None:
        """Count finished steps; at the end of a measuring window, record the rate and maybe switch."""
        if not self.adaptive and self.warned:
            return
        self._steps += steps
        now = self.clock()
        if now - self._start < self.window_s:
            return
        rate = self._steps / (now - self._start)
        if self._warm:
            self._record(rate, now)
        self._warm = True
        self._start, self._steps = self.clock(), 0

    def _record(self, rate: float, now: float) -> None:
        current = self.threads
        self.rates[current] = (rate, now)
        self.peaks[current] = max(self.peaks.get(current, 0.0), rate)
        if self.first_rate is None:
            self.first_rate = rate
        elif not self.warned and rate < self.warn_below * self.first_rate:
            self.warned = True
            hints = [] if self.adaptive else ["the threads setting auto lets the count adapt"]
            if os.environ.get(WAIT_POLICY_VARIABLE, "").strip().upper() != WAIT_POLICY:
                hints.append(f"{WAIT_POLICY_VARIABLE}={WAIT_POLICY} set before the program starts keeps waiting "
                             "threads off the busy cores")
            log.warning("the loop runs at %.3g steps/s, %.0f %% of the %.3g steps/s of its first %.0f s: other "
                        "processes compete for the CPU%s", rate, 100 * rate / self.first_rate, self.first_rate,
                        self.window_s, f" ({'; '.join(hints)})" if hints else "")
        if not self.adaptive:
            return
        other = next(c for c in self.candidates if c != current)
        seen = self.rates.get(other)
        if seen is None or now - seen[1] > self.reprobe_s or rate < self.drop * self.peaks[current]:
            choice = other
        else:
            choice = other if seen[0] > rate else current
        if choice != current:
            self.threads = self.apply(choice)
            self.switches += 1
            log.info("threads %d -> %d (%.3g steps/s with %d)", current, choice, rate, current)

    def summary(self) -> dict[str, object]:
        """What the governor saw: the count in use, the last rate per count, the number of switches."""
        return {"threads": self.threads, "adaptive": self.adaptive, "switches": self.switches,
                "steps_per_s": {str(k): round(v[0], 4) for k, v in sorted(self.rates.items())}}
