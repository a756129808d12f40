"""The compute device setting (``auto``, ``cpu``, ``cuda``, ``cuda:N``): checked before any expensive work, so
that asking for CUDA on a machine without it is one line naming the setting, not a traceback from deep inside
torch; and resolved to the one torch device string every part of the project uses."""

from __future__ import annotations

import re

from hccepose.core.errors import ConfigError

_DEVICE = re.compile(r"^(auto|cpu|cuda|cuda:\d+)$")

#: The device setting that picks CUDA when this machine has it, else the CPU.
AUTO = "auto"


def check_device(device: str | None, field: str = "device") -> None:
    """``auto``, ``cpu``, ``cuda`` or ``cuda:N``, and for CUDA a machine that has it (and that GPU index);
    else ConfigError naming ``field``. None passes (nothing asked for)."""
    if device is None:
        return
    if not _DEVICE.match(device):
        raise ConfigError(f"{device!r} is not a device; use cpu, cuda, cuda:N or auto", field=field)
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"{device}: CUDA is not available on this machine (this torch "
                              f"{torch.__version__} sees no GPU); use the device cpu", field=field)
        index = int(device.split(":")[1]) if ":" in device else 0
        if index >= torch.cuda.device_count():
            raise ConfigError(f"{device}: this machine has {torch.cuda.device_count()} CUDA device(s)", field=field)


def resolve_device(name: str, local_rank: int | None = None) -> str:
    """The torch device string of the setting ``name``: ``auto`` -> ``cuda`` when CUDA is available, else
    ``cpu``; ``cpu``, ``cuda`` and ``cuda:N`` as given. With ``local_rank`` (a DDP rank's GPU), a bare ``cuda``
    (or ``auto`` on a GPU machine) becomes ``cuda:LOCAL_RANK``. ConfigError (field ``device``) for a name that
    is not a device, or CUDA asked for on a machine without it."""
    if name == AUTO:
        import torch

        name = "cuda" if torch.cuda.is_available() else "cpu"
    check_device(name)
    if name == "cuda" and local_rank is not None:
        return f"cuda:{local_rank}"
    return name
