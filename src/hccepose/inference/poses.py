"""What the Estimator returns (:class:`PoseEstimate`), what it needs of a detector (:class:`BoxDetector`) and
the record of one instance between its network stage and its PnP (:class:`PnPJob`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from hccepose.core.geometry import CropBox
from hccepose.detect.boxes import BoxDetection
from hccepose.model.decode import DecodedOutput

if TYPE_CHECKING:
    from hccepose.inference.networks import ObjectNetwork

#: the timed stages of one estimate (PoseEstimate.timings_ms)
STAGES = ("crop", "network", "decode", "pnp", "depth")


class BoxDetector(Protocol):
    """What the Estimator needs of a 2D detector (:class:`hccepose.detect.Detector` is one)."""

    name: str

    @property
    def obj_ids(self) -> Sequence[int]: ...

    def detect(self, image: np.ndarray) -> list[BoxDetection]: ...


@dataclass(eq=False)
class PoseEstimate:
    """One detection's pose (R, t mm, model to camera) with the maps it came from (crop frame)."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    score: float
    success: bool
    reason: str
    inliers: int
    confidence: float
    detection: BoxDetection
    crop: CropBox
    crop_mask: np.ndarray
    front_xyz: np.ndarray
    back_xyz: np.ndarray
    codes: np.ndarray
    mask: np.ndarray | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    modality: str = "rgb"  # "rgbd" when a depth image set the pose
    depth_fallback: str = ""  # why a depth image given was not used for this pose
    track_id: int | None = None  # the Tracker's id of the instance (None from the per-frame Estimator)

    @property
    def has_pose(self) -> bool:
        """True when R and t are a pose: a success, or a pose whose confidence is below ``min_confidence``
        (``success`` False, ``reason`` says so); False when no pose was found (NaN)."""
        return is_pose(self.R, self.t)


def is_pose(R: np.ndarray, t: np.ndarray) -> bool:
    """True when R and t are finite (PnP's "no pose" is NaN)."""
    return bool(np.all(np.isfinite(R)) and np.all(np.isfinite(t)))


@dataclass(eq=False)
class PnPJob:
    """One instance between the network stage and PnP: detection ``index`` of image ``image``, sample
    ``batch_index`` of ``decoded``; ``image_shape`` when the image-sized mask is wanted."""

    image: int
    index: int
    net: ObjectNetwork
    detection: BoxDetection
    crop: CropBox
    K: np.ndarray
    image_shape: tuple[int, int] | None
    decoded: DecodedOutput
    batch_index: int
    shared_ms: dict[str, float]
    depth: np.ndarray | None = None
    prior: tuple[np.ndarray, np.ndarray] | None = None  # the PnP's first hypothesis (a tracker's pose)


def check_image(image: np.ndarray) -> np.ndarray:
    """An RGB uint8 image (H, W, 3), C-contiguous; a grey image (H, W) is repeated to three channels."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be RGB uint8 of shape (H, W, 3), got {image.dtype} {image.shape}")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"image must have at least one pixel, got shape {image.shape}")
    return np.ascontiguousarray(image)
