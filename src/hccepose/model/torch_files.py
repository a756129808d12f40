"""Reading ``torch.save`` files safely: ``weights_only=True`` (no code runs), and every way a file can be broken
(garbage, truncated, a zip without a pickle, a missing record) turned into one ValueError naming the file."""

from __future__ import annotations

import pickle
import struct
import zipfile
from pathlib import Path
from typing import Any

import torch

#: what torch.load raises on a broken file (the pickle, zip and struct layers, and torch's own checks)
READ_ERRORS = (pickle.UnpicklingError, RuntimeError, OSError, EOFError, ValueError, struct.error,
               zipfile.BadZipFile, KeyError, TypeError, AttributeError, IndexError)


def read_torch_file(path: str | Path, what: str = "checkpoint") -> Any:
    """``torch.load(path, map_location="cpu", weights_only=True)``. FileNotFoundError when there is no such
    file; ValueError naming the file (and ``what`` it should be) when it cannot be read."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except READ_ERRORS as e:
        raise ValueError(f"{what} {path} cannot be read ({type(e).__name__}: {e})") from e
