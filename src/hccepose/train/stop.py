"""Stopping a training run cleanly on SIGTERM or Ctrl-C (SIGINT): the first signal is noted and the step loop
ends after the step in flight, so that the run writes its final ``last.pt`` and a ``stopped`` record; a second
signal interrupts at once (KeyboardInterrupt)."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType

#: the signals a run stops on
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class StopRequest:
    """The signal that asked the run to stop (its name, e.g. ``"SIGTERM"``), or None."""

    def __init__(self) -> None:
        self.signal: str | None = None

    def handle(self, signum: int, frame: FrameType | None) -> None:  # noqa: ARG002
        if self.signal is not None:
            raise KeyboardInterrupt  # a second signal: stop now
        self.signal = signal.Signals(signum).name


@contextlib.contextmanager
def stop_on_signals() -> Iterator[StopRequest]:
    """While the body runs, SIGTERM / SIGINT set the yielded request's ``signal`` instead of ending the process
    (only in the main thread, where Python can handle signals; elsewhere the request never fires). The
    previous handlers come back afterwards."""
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return
    old = {s: signal.signal(s, request.handle) for s in STOP_SIGNALS}
    try:
        yield request
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def exit_code(signal_name: str | None) -> int:
    """The shell's code for a process ended by the signal ``signal_name`` (128 + its number; 1 without one)."""
    return 128 + int(signal.Signals[signal_name]) if signal_name else 1
