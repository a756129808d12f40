"""The Estimator: image + K + 2D detections -> 6D poses, one network per object.

Per object, all detections of one image go through its network as one batch:

    box --(1.5x square, core.geometry.square_crop)--> CropBox
        --core.crops.warp_image--> input crop (S x S) --network--> mask logit + front/back code logits at S/2
        --model.decode.decode_output (sigmoid, codec.decode, denormalise with the models_info box)-->
        mask probability and front/back xyz (mm) per crop pixel
        --pnp.solve_pose with geometry.crop_pixel_grid (image point of every output pixel)--> R, t

Score of a pose: the detection score times the PnP confidence (inlier ratio: the share of the scored front and
back points of the predicted mask that reproject within the RANSAC threshold of the final pose).
The predicted visible mask is also returned in image coordinates (the output crop warped back, nearest).

Without boxes, ``estimate(image, K)`` asks the estimator's detector (:class:`hccepose.detect.Detector`, or any
object with ``.obj_ids``, ``.name`` and ``.detect(image)``) and keeps the boxes of the objects that have a network.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from hccepose.config import ConfigError, InferenceSettings
from hccepose.core.crops import crop_mask_to_image, warp_image
from hccepose.core.geometry import CropBox, crop_pixel_grid, square_crop
from hccepose.core.images import normalise_images
from hccepose.core.model_info import ModelInfo
from hccepose.detect.boxes import BoxDetection
from hccepose.detect.predictor import Detector
from hccepose.model.checkpoint import build_model, load_checkpoint
from hccepose.model.decode import decode_output
from hccepose.pnp.solver import solve_pose

__all__ = ["STAGES", "BoxDetector", "Estimator", "ObjectNetwork", "PoseEstimate", "crop_mask_to_image",
           "inference_settings", "resolve_checkpoint"]

log = logging.getLogger(__name__)

STAGES = ("crop", "network", "decode", "pnp")


class BoxDetector(Protocol):
    """What the Estimator needs of a 2D detector (:class:`hccepose.detect.Detector` is one)."""

    name: str

    @property
    def obj_ids(self) -> Sequence[int]: ...

    def detect(self, image: np.ndarray) -> list[BoxDetection]: ...


def inference_settings(settings: InferenceSettings | None = None, **overrides: Any) -> InferenceSettings:
    """``settings`` (default: the defaults) with ``overrides`` (InferenceSettings field names) applied and checked;
    an unknown name or a bad value raises ConfigError naming it."""
    base = settings if settings is not None else InferenceSettings()
    if not isinstance(base, InferenceSettings):
        raise ConfigError(f"settings must be an InferenceSettings, got {type(base).__name__}")
    names = {f.name for f in dataclasses.fields(InferenceSettings)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(f"unknown inference setting(s) {unknown}; known: {sorted(names)}")
    return dataclasses.replace(base, **overrides) if overrides else base  # replace() validates (__post_init__)


_SETTING_NAMES = frozenset(f.name for f in dataclasses.fields(InferenceSettings))


@dataclass
class ObjectNetwork:
    """A trained network for one object with what decoding its output needs."""

    obj_id: int
    model: torch.nn.Module
    info: ModelInfo
    scheme: str
    levels: int
    input_size: int
    output_size: int
    crop_scale: float = 1.5
    decode_levels: int | None = None  # decode from the first levels only (chosen at the end of training)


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


class Estimator:
    """Pose estimation with one trained network per object id."""

    def __init__(self, networks: Sequence[ObjectNetwork], device: str = "cpu",
                 settings: InferenceSettings | None = None, detector: BoxDetector | None = None, **overrides: Any):
        """``settings``: how outputs become poses (:class:`hccepose.config.InferenceSettings`); ``overrides`` are
        its field names (``strategy="f"``, ``mask_threshold=0.7``, ...) applied over it. ``threshold_px``: the RANSAC
        inlier threshold in image pixels (the paper's 2 px), raised per crop to ``threshold_output_px`` network
        output pixels when those are larger (a coarse output, or a large object: a crop of side s at output size n
        makes each output pixel s / n image pixels wide). ``refine_error``: what the final PnP refinement minimises
        (``pnp.refine_pose``). ``mask_threshold``: the mask probability from which a pixel is the object's (its
        correspondences are used). ``detector``: where ``estimate`` takes boxes from when it is given none."""
        self.settings = inference_settings(settings, **overrides)
        self.networks = {n.obj_id: n for n in networks}
        if len(self.networks) != len(networks):
            raise ValueError("two checkpoints are for the same object id")
        self.device = torch.device(device)
        for net in self.networks.values():
            net.model.to(self.device, memory_format=torch.channels_last).eval()  # NHWC: faster convolutions
        self.detector: BoxDetector | None = None
        if detector is not None:
            self.set_detector(detector)

    def __getattr__(self, name: str) -> Any:
        """The settings read as attributes (``est.strategy``, ``est.seed``, ...: the Estimator's keyword arguments
        before InferenceSettings existed)."""
        if name in _SETTING_NAMES and "settings" in self.__dict__:
            return getattr(self.settings, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def set_detector(self, detector: BoxDetector) -> None:
        """Use ``detector`` for ``estimate`` without boxes. ValueError naming both id lists when it knows none of
        the networks' objects; its other objects are ignored, networks it cannot box are logged."""
        det_ids = sorted(int(i) for i in detector.obj_ids)
        common = set(det_ids) & set(self.networks)
        name = getattr(detector, "name", "detector")
        if self.networks and not common:
            raise ValueError(f"{name} detects objects {det_ids}, the pose checkpoints are for objects {self.obj_ids}: "
                             f"no object in common (a detector trained on another dataset?)")
        unboxed = sorted(set(self.networks) - common)
        if unboxed:
            log.warning("%s detects objects %s: the pose networks of objects %s get no boxes from it", name, det_ids,
                        unboxed)
        self.detector = detector

    def inlier_threshold(self, crop: CropBox, output_size: int) -> float:
        """The RANSAC threshold (image pixels) for one crop: see ``__init__``."""
        return max(self.threshold_px, self.threshold_output_px * crop.side / output_size)

    @classmethod
    def from_checkpoints(cls, paths: Sequence[str | Path], device: str = "cpu",
                         settings: InferenceSettings | None = None,
                         detector: str | Path | BoxDetector | None = None, **overrides: Any) -> Estimator:
        """Load checkpoints (files, or run directories holding best.pt / last.pt); ``detector``: a detector run
        folder (RUN/detector.pt), its file, or a detector object. The settings are checked, and the detector is
        loaded and matched with the checkpoints' objects, before any pose checkpoint is read."""
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise RuntimeError(f"device {device!r} requested but CUDA is not available")
        settings = inference_settings(settings, **overrides)
        if isinstance(detector, (str, Path)):
            detector = Detector.from_checkpoint(detector, device=device)
        networks = []
        for path in paths:
            ckpt = load_checkpoint(resolve_checkpoint(path))
            networks.append(ObjectNetwork(
                obj_id=ckpt.obj_id, model=build_model(ckpt, "cpu"), info=ckpt.info, scheme=ckpt.scheme,
                levels=ckpt.levels, input_size=ckpt.input_size, output_size=ckpt.output_size,
                crop_scale=ckpt.crop_scale, decode_levels=ckpt.decode_levels,
            ))
        return cls(networks, device=device, settings=settings, detector=detector)

    @property
    def obj_ids(self) -> list[int]:
        return sorted(self.networks)

    def detect(self, image_rgb: np.ndarray) -> list[BoxDetection]:
        """The detector's boxes of the objects that have a network, best first (ValueError without a detector)."""
        if self.detector is None:
            raise ValueError("no detections given and the Estimator has no detector: pass detections=[...], or "
                             "build it with a detector (Estimator.from_checkpoints(paths, detector=RUN) or "
                             "Estimator(networks, detector=...))")
        return [d for d in self.detector.detect(_check_image(image_rgb)) if d.obj_id in self.networks]

    def estimate(self, image_rgb: np.ndarray, K: np.ndarray, detections: Sequence[BoxDetection] | None = None,
                 image_mask: bool = True) -> list[PoseEstimate]:
        """Poses for the detections whose object has a network (others are ignored), in detection order. With no
        ``detections``, the estimator's detector gives them (:meth:`detect`)."""
        image_rgb = _check_image(image_rgb)
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ValueError(f"K must be a finite 3x3 matrix, got shape {K.shape}")
        if detections is None:
            detections = self.detect(image_rgb)
        groups: dict[int, list[int]] = defaultdict(list)
        for i, det in enumerate(detections):
            if det.obj_id in self.networks:
                groups[det.obj_id].append(i)
        out: dict[int, PoseEstimate] = {}
        for indices in groups.values():
            estimates = self._estimate_object(image_rgb, K, [detections[i] for i in indices], image_mask)
            out.update(zip(indices, estimates))
        return [out[i] for i in sorted(out)]

    def _estimate_object(self, image: np.ndarray, K: np.ndarray, dets: Sequence[BoxDetection],
                         image_mask: bool) -> list[PoseEstimate]:
        net = self.networks[dets[0].obj_id]
        t0 = time.perf_counter()
        crops = [square_crop(d.bbox, scale=net.crop_scale) for d in dets]
        batch = np.stack([warp_image(image, c, net.input_size) for c in crops])
        t1 = time.perf_counter()
        with torch.inference_mode():
            out = net.model(normalise_images(torch.from_numpy(batch).to(self.device), channels_last=True))
            if out.device.type == "cuda":
                torch.cuda.synchronize(out.device)  # the network stage's time is the network's, not the decode's
            t2 = time.perf_counter()
            dec = decode_output(out, net.scheme, net.levels, net.info, decode_levels=net.decode_levels,
                                mask_threshold=self.mask_threshold, dtype=np.float32)
        t3 = time.perf_counter()
        shared = {"crop": (t1 - t0) * 1e3 / len(dets), "network": (t2 - t1) * 1e3 / len(dets),
                  "decode": (t3 - t2) * 1e3 / len(dets)}
        results = []
        for b, (det, crop) in enumerate(zip(dets, crops)):
            t4 = time.perf_counter()
            pnp = solve_pose(dec.mask[b], dec.front_xyz[b], dec.back_xyz[b], crop_pixel_grid(crop, net.output_size),
                             K, strategy=self.strategy, iterations=self.iterations,
                             threshold_px=self.inlier_threshold(crop, net.output_size),
                             rng=self.seed, refine_error=self.refine_error)
            t5 = time.perf_counter()
            full_mask = crop_mask_to_image(dec.mask[b], crop, image.shape[:2]) if image_mask else None
            results.append(PoseEstimate(
                obj_id=det.obj_id, R=pnp.R, t=pnp.t, score=float(det.score * pnp.confidence) if pnp.success else 0.0,
                success=pnp.success, reason=pnp.reason, inliers=pnp.inliers, confidence=pnp.confidence,
                detection=det, crop=crop, crop_mask=dec.mask[b], front_xyz=dec.front_xyz[b].astype(np.float32),
                back_xyz=dec.back_xyz[b].astype(np.float32), codes=dec.channel_first_codes(b), mask=full_mask,
                timings_ms={**shared, "pnp": (t5 - t4) * 1e3},
            ))
        return results


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or a run directory's best.pt (else last.pt)."""
    path = Path(path)
    if path.is_dir():
        for name in ("best.pt", "last.pt"):
            if (path / name).is_file():
                return path / name
        raise FileNotFoundError(f"{path}: run directory has no best.pt or last.pt")
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    return path


def _check_image(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be RGB uint8 of shape (H, W, 3), got {image.dtype} {image.shape}")
    return np.ascontiguousarray(image)
