"""What the method knows of an object besides its mesh: diameter, the bounding box that normalises object
coordinates to [0, 1], and its symmetries (mm), as one entry of BOP's models_info.json holds them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hccepose.core.records import ArrayRecord, array_field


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
