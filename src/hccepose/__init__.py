"""hccepose: HccePose(BF) 6D pose estimation from RGB images (ICCV 2025).

``from hccepose import Estimator`` (and ``PoseEstimate``, the settings records ``InferenceSettings``,
``PnPSettings``, ``RGBDSettings``, ``PredictConfig``): imported on first use, so that ``import hccepose`` stays
light (no numpy-heavy modules, no torch)."""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: the names exported lazily, with the module that defines each
_LAZY = {
    "Estimator": "hccepose.inference.estimator",
    "PoseEstimate": "hccepose.inference.poses",
    "InferenceSettings": "hccepose.inference.settings",
    "PredictConfig": "hccepose.inference.config",
    "PnPSettings": "hccepose.pnp.settings",
    "RGBDSettings": "hccepose.rgbd.settings",
}

__all__ = ["Estimator", "InferenceSettings", "PnPSettings", "PoseEstimate", "PredictConfig", "RGBDSettings",
           "__version__"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'hccepose' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
