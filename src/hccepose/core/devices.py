"""The ``--device`` argument: checked before any expensive work, so that asking for CUDA on a machine without
it is one line naming the argument, not a traceback from deep inside torch."""

from __future__ import annotations

import re

_DEVICE = re.compile(r"^(auto|cpu|cuda|cuda:\d+)$")


def check_device(device: str | None, arg: str = "--device") -> None:
    """``auto``, ``cpu``, ``cuda`` or ``cuda:N``, and for CUDA a machine that has it: ValueError naming ``arg``."""
    if device is None:
        return
    if not _DEVICE.match(device):
        raise ValueError(f"{arg}: {device!r} is not a device; use cpu, cuda, cuda:N or auto")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ValueError(f"{arg} {device}: CUDA is not available on this machine (this torch "
                             f"{torch.__version__} sees no GPU); use --device cpu")
        index = int(device.split(":")[1]) if ":" in device else 0
        if index >= torch.cuda.device_count():
            raise ValueError(f"{arg} {device}: this machine has {torch.cuda.device_count()} CUDA device(s)")
