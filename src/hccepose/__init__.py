"""hccepose: HccePose(BF) 6D pose estimation from RGB images (ICCV 2025).

``from hccepose import Estimator`` (and ``PoseEstimate``, the settings records ``InferenceSettings``,
``PnPSettings``, ``RGBDSettings``, ``PredictConfig``): imported on first use, so that ``import hccepose`` stays
light (no numpy-heavy modules, no torch)."""

from __future__ import annotations

from hccepose.core.lazy import lazy_exports

__version__ = "0.1.0"

#: public name -> the submodule defining it, imported on first use
_EXPORTS = {
    "Estimator": "inference.estimator",
    "PoseEstimate": "inference.poses",
    "InferenceSettings": "inference.settings",
    "PredictConfig": "inference.config",
    "PnPSettings": "pnp.settings",
    "RGBDSettings": "rgbd.settings",
    "Tracker": "inference.tracker",
}

__all__ = [*sorted(_EXPORTS), "__version__"]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
