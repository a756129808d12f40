"""What the method knows of an object besides its mesh: diameter, the bounding box that normalises object
coordinates to [0, 1], and its symmetries (mm), as one entry of BOP's models_info.json holds them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hccepose.core.records import ArrayRecord, array_field

_AXES = ("x", "y", "z")


@dataclass(frozen=True, eq=False)
class ContinuousSymmetry(ArrayRecord):
    """Rotational symmetry about ``axis`` through ``offset`` (mm), as in BOP's ``symmetries_continuous``."""

    axis: np.ndarray
    offset: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "axis", array_field(self.axis, (3,), "ContinuousSymmetry.axis"))
        object.__setattr__(self, "offset", array_field(self.offset, (3,), "ContinuousSymmetry.offset"))


@dataclass(eq=False)
class ModelInfo(ArrayRecord):
    """One entry of models_info.json. ``min_xyz``/``size_xyz`` give the bounding box used to normalise
    object coordinates to [0, 1]; discrete symmetries are 4x4 matrices with the translation in mm."""

    diameter: float
    min_xyz: np.ndarray
    size_xyz: np.ndarray
    symmetries_discrete: list[np.ndarray] = field(default_factory=list)
    symmetries_continuous: list[ContinuousSymmetry] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.diameter = float(self.diameter)
        self.min_xyz = array_field(self.min_xyz, (3,), "ModelInfo.min_xyz")
        self.size_xyz = array_field(self.size_xyz, (3,), "ModelInfo.size_xyz")
        self.symmetries_discrete = [
            array_field(s, (4, 4), f"ModelInfo.symmetries_discrete[{i}]")
            for i, s in enumerate(self.symmetries_discrete)
        ]
        self.symmetries_continuous = [
            s if isinstance(s, ContinuousSymmetry) else ContinuousSymmetry(**s) for s in self.symmetries_continuous
        ]

    @property
    def is_symmetric(self) -> bool:
        return bool(self.symmetries_discrete or self.symmetries_continuous)

    def to_dict(self) -> dict[str, Any]:
        """The models_info.json entry of this object (plain floats; symmetry keys only where there are
        symmetries): ``diameter``, ``min_x``, ``size_x``, ... ``size_z``, ``symmetries_discrete`` (16 floats
        each, row-major), ``symmetries_continuous`` (``axis``, ``offset``). Checkpoints store the same entry."""
        entry: dict[str, Any] = {"diameter": float(self.diameter)}
        for a, lo, size in zip(_AXES, self.min_xyz, self.size_xyz):
            entry[f"min_{a}"] = float(lo)
            entry[f"size_{a}"] = float(size)
        if self.symmetries_discrete:
            entry["symmetries_discrete"] = [[float(v) for v in s.ravel()] for s in self.symmetries_discrete]
        if self.symmetries_continuous:
            entry["symmetries_continuous"] = [
                {"axis": [float(v) for v in s.axis], "offset": [float(v) for v in s.offset]}
                for s in self.symmetries_continuous
            ]
        return entry

    @classmethod
    def from_dict(cls, entry: dict[str, Any]) -> ModelInfo:
        """The inverse of :meth:`to_dict`. Also reads the form checkpoints of format version 1 stored
        (``min_xyz`` / ``size_xyz`` lists, 4 x 4 nested symmetry matrices). KeyError on a missing field,
        ValueError on a value of the wrong shape."""
        if "min_xyz" in entry:
            mins, sizes = entry["min_xyz"], entry["size_xyz"]
        else:
            mins = [entry[f"min_{a}"] for a in _AXES]
            sizes = [entry[f"size_{a}"] for a in _AXES]
        return cls(diameter=entry["diameter"], min_xyz=mins, size_xyz=sizes,
                   symmetries_discrete=list(entry.get("symmetries_discrete", [])),
                   symmetries_continuous=[ContinuousSymmetry(axis=s["axis"], offset=s["offset"])
                                          for s in entry.get("symmetries_continuous", [])])
