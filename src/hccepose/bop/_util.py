"""Shared helpers of the BOP readers: JSON I/O with clear errors, typed field access, record equality."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from hccepose.bop.errors import BopFormatError
from hccepose.core.io import atomic_write_text
from hccepose.core.records import ArrayRecord, array_field, values_equal  # noqa: F401 (re-exported)

_NUMBER = (int, float)


def read_json(path: str | Path) -> Any:
    """Load a JSON file; a missing or unparsable file raises BopFormatError naming it."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise BopFormatError(f"{path}: file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BopFormatError(f"{path}: not valid JSON ({e})") from None


def write_json(path: str | Path, data: Any) -> None:
    """Write JSON the way the BOP toolkit lays it out: one top-level key (or list item) per line.

    Floats are written with ``repr`` precision, so reading back gives the identical numbers; NaN is refused.
    """
    path = Path(path)

    def dump(v: Any) -> str:
        try:
            return json.dumps(v, separators=(", ", ": "), allow_nan=False)
        except ValueError as e:
            raise BopFormatError(f"{path}: cannot write NaN/inf values ({e})") from None

    if isinstance(data, dict):
        body = ",\n".join(f"  {json.dumps(str(k))}: {dump(v)}" for k, v in data.items())
        text = "{\n" + body + "\n}\n" if data else "{}\n"
    elif isinstance(data, list):
        body = ",\n".join(f"  {dump(v)}" for v in data)
        text = "[\n" + body + "\n]\n" if data else "[]\n"
    else:
        text = dump(data) + "\n"
    atomic_write_text(path, text)


def int_key(key: str, where: str) -> int:
    """A JSON object key that must be an integer id written as a string."""
    try:
        return int(key)
    except (TypeError, ValueError):
        raise BopFormatError(f"{where}: key {key!r} is not an integer id") from None


def require_dict(value: Any, where: str) -> dict:
    if not isinstance(value, dict):
        raise BopFormatError(f"{where}: expected a JSON object, got {type(value).__name__}")
    return value


def require_list(value: Any, where: str) -> list:
    if not isinstance(value, list):
        raise BopFormatError(f"{where}: expected a JSON list, got {type(value).__name__}")
    return value


def get_field(entry: Any, name: str, where: str) -> Any:
    """``entry[name]`` of a JSON object, or BopFormatError naming ``where`` and the field."""
    if not isinstance(entry, dict):
        raise BopFormatError(f"{where}: expected a JSON object, got {type(entry).__name__}")
    try:
        return entry[name]
    except KeyError:
        raise BopFormatError(f"{where}: missing field '{name}'") from None


def as_float(value: Any, name: str, where: str, finite: bool = True) -> float:
    """A number field (int or float, not bool); NaN/inf rejected when ``finite``."""
    if isinstance(value, bool) or not isinstance(value, _NUMBER):
        raise BopFormatError(f"{where}: field '{name}' must be a number, got {value!r}")
    try:
        v = float(value)
    except OverflowError:
        raise BopFormatError(f"{where}: field '{name}' is too large: {value!r:.40}") from None
    if finite and not math.isfinite(v):
        raise BopFormatError(f"{where}: field '{name}' is {v} (NaN/inf not allowed)")
    return v


def as_int(value: Any, name: str, where: str) -> int:
    """An integer field (a float with an integral value is accepted)."""
    if isinstance(value, bool) or not isinstance(value, _NUMBER):
        raise BopFormatError(f"{where}: field '{name}' must be an integer, got {value!r}")
    if isinstance(value, float):
        if not value.is_integer():
            raise BopFormatError(f"{where}: field '{name}' must be an integer, got {value!r}")
        return int(value)
    return value


def as_floats(value: Any, n: int, name: str, where: str) -> np.ndarray:
    """A list of exactly ``n`` finite numbers -> float64 array (n,)."""
    if not isinstance(value, (list, tuple)) or len(value) != n:
        got = f"{len(value)} values" if isinstance(value, (list, tuple)) else repr(value)
        raise BopFormatError(f"{where}: field '{name}' must be a list of {n} numbers, got {got}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, _NUMBER):
            raise BopFormatError(f"{where}: field '{name}' must hold numbers only, got {v!r}")
    try:
        arr = np.array(value, dtype=np.float64)
    except OverflowError:
        raise BopFormatError(f"{where}: field '{name}' holds a number too large for a float") from None
    if not np.isfinite(arr).all():
        raise BopFormatError(f"{where}: field '{name}' contains NaN/inf: {value}")
    return arr


def as_ints(value: Any, n: int, name: str, where: str) -> tuple[int, ...]:
    """A list of exactly ``n`` integers -> tuple of ints."""
    if not isinstance(value, (list, tuple)) or len(value) != n:
        got = f"{len(value)} values" if isinstance(value, (list, tuple)) else repr(value)
        raise BopFormatError(f"{where}: field '{name}' must be a list of {n} integers, got {got}")
    return tuple(as_int(v, name, where) for v in value)


def check_finite(arr: np.ndarray, name: str, where: str) -> None:
    if not np.isfinite(arr).all():
        raise BopFormatError(f"{where}: field '{name}' contains NaN/inf")


def floats_list(arr: np.ndarray) -> list[float]:
    """Flatten an array into a list of Python floats (row-major) for JSON."""
    return [float(x) for x in np.asarray(arr, dtype=np.float64).ravel()]
