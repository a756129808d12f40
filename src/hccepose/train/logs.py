"""What a run reports while it trains: ``metrics.jsonl`` and TensorBoard (main rank only), the loss window
averaged into each train log line, and the tqdm progress bar."""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path
from typing import Any

from hccepose.core.io import note_written

log = logging.getLogger(__name__)

WINDOW_KEYS = ("loss", "mask_loss", "code_loss", "bit_error")

#: the expected-time line: measured over ESTIMATE_STEPS steps after the first ESTIMATE_SKIP (warm-up)
ESTIMATE_SKIP, ESTIMATE_STEPS = 5, 20


class MetricsLogger:
    """metrics.jsonl (one JSON object per record, ``"kind": "train"|"val"|"decode_levels"|"end"``) + TensorBoard
    scalars under ``RUN_DIR/tb`` (main rank only; without ``enabled`` every call is a no-op)."""

    def __init__(self, run_dir: Path, tensorboard: bool, enabled: bool) -> None:
        self.enabled = enabled
        self.writer = None
        if not enabled:
            return
        self.path = run_dir / "metrics.jsonl"
        note_written(self.path)  # appended, not written through core.io: listed in the folder's manifest here
        if tensorboard:
            note_written(run_dir / "tb")
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.writer = SummaryWriter(log_dir=str(run_dir / "tb"))
            except ImportError as e:
                log.warning("no TensorBoard logs: %s", e)

    def write(self, record: dict[str, Any]) -> None:
        """Append one record (needs ``step`` and ``kind``); its finite numbers go to TensorBoard as ``kind/key``."""
        if not self.enabled:
            return
        with open(self.path, "a") as f:
            f.write(json.dumps(record) + "\n")
        if self.writer is not None:
            step, kind = record["step"], record["kind"]
            for k, v in record.items():
                if k not in ("step", "kind") and isinstance(v, (int, float)) and math.isfinite(v):
                    self.writer.add_scalar(f"{kind}/{k}", v, step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


class LossWindow:
    """The good steps' losses since the last train log line (their means go into the next one)."""

    def __init__(self) -> None:
        self.reset(time.monotonic())

    def reset(self, now: float) -> None:
        self.sums: dict[str, float] = {}
        self.steps = 0
        self.started = now

    def add(self, stats: dict[str, float]) -> None:
        """One good step's loss statistics (non-finite entries are left out of the means)."""
        for k in WINDOW_KEYS:
            if math.isfinite(stats[k]):
                self.sums[k] = self.sums.get(k, 0.0) + stats[k]
        self.steps += 1

    def means(self) -> dict[str, float]:
        return {k: v / max(self.steps, 1) for k, v in self.sums.items()}


class ProgressBar:
    """A tqdm bar over the run's steps (ETA, loss); or, with ``log_seconds`` and no bar, one log line at most every
    ``log_seconds`` seconds (step, share done, loss, steps/s, ETA) so that a run without a terminal still shows
    that it is alive; or nothing. The step total stays fixed; a time-budgeted run (``budget_minutes``) shows the
    budget used beside it (``budget 1.2/5 min``), since it ends at whichever comes first.

    Once per run, after ``ESTIMATE_SKIP + ESTIMATE_STEPS`` steps, it prints the expected time of the rest
    (:meth:`estimate_line`), measured over the steps after the first ``ESTIMATE_SKIP`` (kernel compilation).
    """

    def __init__(self, enabled: bool, total: int, initial: int, desc: str, log_seconds: float | None = None,
                 clock=time.monotonic, budget_minutes: float | None = None) -> None:
        self.bar = None
        self.total, self.step, self.desc, self.log_seconds, self.clock = total, initial, desc, log_seconds, clock
        self.budget_minutes = budget_minutes
        self._start_step, self._start = initial, clock()
        self._last_log = self._start
        self._estimate_from: float | None = None  # when step initial + ESTIMATE_SKIP was done
        self.estimate: str | None = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, desc=desc, unit="it", dynamic_ncols=True)

    def budget_text(self, now: float) -> str | None:
        """``budget U/B min``: the time budget used so far (None without one)."""
        if self.budget_minutes is None:
            return None
        return f"budget {(now - self._start) / 60:.1f}/{self.budget_minutes:g} min"

    def update(self, loss: float | None) -> None:
        """One step done."""
        self.step += 1
        self._maybe_estimate()
        if self.bar is not None:
            self.bar.update(1)
            post = {} if loss is None else {"loss": f"{loss:.4f}"}
            budget = self.budget_text(self.clock())
            if budget is not None:
                post["time"] = budget
            if post:
                self.bar.set_postfix(post, refresh=False)
        elif self.log_seconds is not None:
            now = self.clock()
            if now - self._last_log >= self.log_seconds or self.step >= self.total:
                self._last_log = now
                log.info("%s", self.line(loss, now))

    def _maybe_estimate(self) -> None:
        done = self.step - self._start_step
        if done == ESTIMATE_SKIP:
            self._estimate_from = self.clock()
        elif done == ESTIMATE_SKIP + ESTIMATE_STEPS and self._estimate_from is not None and self.step < self.total:
            self.estimate = self.estimate_line(ESTIMATE_STEPS / max(self.clock() - self._estimate_from, 1e-9))
            if self.bar is not None:
                self.bar.write(self.estimate)
            elif self.log_seconds is not None:  # the log-line mode; silent where the bar is off (other DDP ranks)
                log.info("%s", self.estimate)

    def estimate_line(self, rate: float) -> str:
        """``desc: R steps/s over steps A-B, expected M min for the remaining N steps``."""
        first = self._start_step + ESTIMATE_SKIP
        left = self.total - self.step
        return (f"{self.desc}: {rate:.2f} steps/s over steps {first + 1}-{first + ESTIMATE_STEPS}, expected "
                f"{left / rate / 60:.1f} min for the remaining {left} steps")

    def line(self, loss: float | None, now: float) -> str:
        """``desc: step S/T (P %), loss L, R steps/s, ETA E``."""
        rate = (self.step - self._start_step) / max(now - self._start, 1e-9)
        eta = (self.total - self.step) / rate if rate > 0 else float("inf")
        loss_text = "n/a" if loss is None else f"{loss:.4f}"
        eta_text = f"{eta / 60:.1f} min" if math.isfinite(eta) else "unknown"
        budget = self.budget_text(now)
        return (f"{self.desc}: step {self.step}/{self.total} ({100 * self.step / max(self.total, 1):.1f} %), "
                f"loss {loss_text}, {rate:.2f} steps/s, ETA {eta_text}" + (f", {budget}" if budget else ""))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
