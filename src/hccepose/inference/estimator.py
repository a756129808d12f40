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
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from hccepose.core.crops import crop_mask_to_image, warp_image
from hccepose.core.geometry import CropBox, crop_pixel_grid, square_crop
from hccepose.core.images import normalise_images
from hccepose.core.model_info import ModelInfo
from hccepose.detect.boxes import BoxDetection
from hccepose.model.checkpoint import build_model, load_checkpoint
from hccepose.model.decode import decode_output
from hccepose.pnp.solver import solve_pose

__all__ = ["STAGES", "Estimator", "ObjectNetwork", "PoseEstimate", "crop_mask_to_image", "resolve_checkpoint"]

STAGES = ("crop", "network", "decode", "pnp")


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

    def __init__(self, networks: Sequence[ObjectNetwork], device: str = "cpu", strategy: str = "bfu",
                 iterations: int = 150, threshold_px: float = 2.0, threshold_output_px: float = 1.5, seed: int = 0,
                 refine_error: str = "object", mask_threshold: float = 0.5):
        """``threshold_px``: the RANSAC inlier threshold in image pixels (the paper's 2 px), raised per crop to
        ``threshold_output_px`` network output pixels when those are larger (a coarse output, or a large
        object: a crop of side s at output size n makes each output pixel s / n image pixels wide).
        ``refine_error``: what the final PnP refinement minimises (``pnp.refine_pose``). ``mask_threshold``: the
        mask probability from which a pixel is the object's (its correspondences are used)."""
        if not 0.0 < mask_threshold < 1.0:
            raise ValueError(f"mask_threshold must be in (0, 1), got {mask_threshold!r}")
        self.networks = {n.obj_id: n for n in networks}
        if len(self.networks) != len(networks):
            raise ValueError("two checkpoints are for the same object id")
        self.device = torch.device(device)
        for net in self.networks.values():
            net.model.to(self.device, memory_format=torch.channels_last).eval()  # NHWC: faster convolutions
        self.strategy, self.iterations, self.threshold_px, self.seed = strategy, iterations, threshold_px, seed
        self.threshold_output_px, self.refine_error = threshold_output_px, refine_error
        self.mask_threshold = float(mask_threshold)

    def inlier_threshold(self, crop: CropBox, output_size: int) -> float:
        """The RANSAC threshold (image pixels) for one crop: see ``__init__``."""
        return max(self.threshold_px, self.threshold_output_px * crop.side / output_size)

    @classmethod
    def from_checkpoints(cls, paths: Sequence[str | Path], device: str = "cpu", **kwargs) -> Estimator:
        """Load checkpoints (files, or run directories holding best.pt / last.pt)."""
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise RuntimeError(f"device {device!r} requested but CUDA is not available")
        networks = []
        for path in paths:
            ckpt = load_checkpoint(resolve_checkpoint(path))
            networks.append(ObjectNetwork(
                obj_id=ckpt.obj_id, model=build_model(ckpt, "cpu"), info=ckpt.info, scheme=ckpt.scheme,
                levels=ckpt.levels, input_size=ckpt.input_size, output_size=ckpt.output_size,
                crop_scale=ckpt.crop_scale, decode_levels=ckpt.decode_levels,
            ))
        return cls(networks, device=device, **kwargs)

    @property
    def obj_ids(self) -> list[int]:
        return sorted(self.networks)

    def estimate(self, image_rgb: np.ndarray, K: np.ndarray, detections: Sequence[BoxDetection],
                 image_mask: bool = True) -> list[PoseEstimate]:
        """Poses for the detections whose object has a network (others are ignored), in detection order."""
        image_rgb = _check_image(image_rgb)
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ValueError(f"K must be a finite 3x3 matrix, got shape {K.shape}")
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
