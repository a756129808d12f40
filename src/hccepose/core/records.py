"""Dataclass records that hold numpy arrays: exact equality and validated array fields."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np


class ArrayRecord:
    """Mixin for dataclasses holding numpy arrays: ``==`` compares arrays element-wise (exact)."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(
            values_equal(getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self)  # type: ignore[arg-type]
        )

    __hash__ = None  # type: ignore[assignment]


def values_equal(a: Any, b: Any) -> bool:
    """Exact equality that understands numpy arrays nested in lists/tuples/dicts."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape and bool(
            np.array_equal(a, b)
        )
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(values_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(values_equal(a[k], b[k]) for k in a)
    return bool(a == b)


def array_field(value: Any, shape: tuple[int, ...], name: str, dtype: type = np.float64) -> np.ndarray:
    """Coerce a record constructor argument to an array of ``shape`` (ValueError naming the field)."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: cannot convert to a {dtype.__name__} array ({e})") from None
    if arr.size != int(np.prod(shape)):
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr.reshape(shape)
