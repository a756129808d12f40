"""A trained detector on whole images: :class:`Detector` (``.detect(image_rgb) -> list[BoxDetection]``) and
:class:`DetectorSource`, the adapter that lets the pose pipeline take its boxes like a detection file's."""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from hccepose.bop import BopSplit, Detection
from hccepose.core.images import normalise_images
from hccepose.detect.boxes import BoxDetection
from hccepose.detect.checkpoint import load_detector_checkpoint
from hccepose.detect.network import CentreBoxNet, DetectorConfig, build_detector
from hccepose.detect.targets import decode_boxes

log = logging.getLogger(__name__)


def keep_top_k_per_object(dets: Sequence[BoxDetection], top_k: int | None) -> list[BoxDetection]:
    """The ``top_k`` best-scored detections of each object (all when None), best first."""
    ranked = sorted(dets, key=lambda d: -d.score)
    if top_k is None:
        return ranked
    counts: dict[int, int] = {}
    out = []
    for d in ranked:
        if counts.get(d.obj_id, 0) < top_k:
            counts[d.obj_id] = counts.get(d.obj_id, 0) + 1
            out.append(d)
    return out


def merge_flipped(heat_logits: torch.Tensor, dist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The outputs of a batch [image, its left-right mirror] ([2, K, h, w], [2, 4, h, w]) -> one output
    ([1, K, h, w] logits of the mean probability, [1, 4, h, w] mean distances): the mirror's maps are flipped
    back and its left / right distances swapped. Exact on a padded input, whose width is whole cells."""
    mirror_heat = torch.flip(heat_logits[1:2], dims=[3])
    mirror_dist = torch.flip(dist[1:2], dims=[3])[:, [2, 1, 0, 3]]
    p = (torch.sigmoid(heat_logits[:1].float()) + torch.sigmoid(mirror_heat.float())) / 2
    return torch.logit(p.clamp(1e-6, 1 - 1e-6)), (dist[:1].float() + mirror_dist.float()) / 2


class Detector:
    """A detector network with its config: image (uint8 RGB HxWx3) -> boxes in image pixels (BOP [x, y, w, h]).

    ``min_score``: detections below it are dropped; ``top_k``: at most this many per object; ``max_dets``:
    heatmap peaks read per image before those filters; ``flip``: also run the mirrored image (in the same
    batch) and average both outputs (:func:`merge_flipped`): better boxes for twice the network's work.
    """

    def __init__(self, net: CentreBoxNet, cfg: DetectorConfig, device: str | torch.device = "cpu",
                 min_score: float = 0.05, top_k: int | None = None, max_dets: int = 100,
                 name: str = "detector", flip: bool = False) -> None:
        if not 0.0 <= min_score <= 1.0:
            raise ValueError(f"min_score must be in [0, 1], got {min_score}")
        if top_k is not None and top_k < 1:
            raise ValueError(f"top_k must be >= 1, got {top_k}")
        self.device = torch.device(device)
        self.net = net.to(self.device, memory_format=torch.channels_last).eval()
        self.cfg, self.min_score, self.top_k, self.max_dets, self.name = cfg, min_score, top_k, max_dets, name
        self.flip = bool(flip)
        self.last_time_s = 0.0

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", **kwargs: object) -> Detector:
        """Load RUN/detector.pt (or a checkpoint file)."""
        ckpt = load_detector_checkpoint(path)
        net = build_detector(ckpt["config"])
        net.load_state_dict(ckpt["model"])
        kwargs.setdefault("name", f"detector:{Path(path).name}")
        return cls(net, ckpt["config"], device, **kwargs)  # type: ignore[arg-type]

    @property
    def obj_ids(self) -> tuple[int, ...]:
        return self.cfg.obj_ids

    def check_objects(self, obj_ids: Sequence[int]) -> None:
        """ValueError when the detector was not trained for every one of ``obj_ids``."""
        missing = sorted(set(obj_ids) - set(self.cfg.obj_ids))
        if missing:
            raise ValueError(f"{self.name} was trained for objects {list(self.cfg.obj_ids)}, not for {missing} "
                             f"(train a detector on this dataset: hccepose detector train)")

    def _input(self, image: np.ndarray) -> tuple[torch.Tensor, float, float]:
        """The network input (resized by input_scale, padded to a multiple of the trunk's stride) and the
        x / y factors from input pixels back to image pixels."""
        h, w = image.shape[:2]
        s = self.cfg.input_scale
        nw, nh = max(1, round(w * s)), max(1, round(h * s))
        small = image if (nw, nh) == (w, h) else cv2.resize(
            image, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
        x = normalise_images(torch.from_numpy(np.ascontiguousarray(small)).to(self.device)[None],
                             channels_last=True)
        mult = 2 ** (self.cfg.stages + 1)
        x = F.pad(x, (0, -nw % mult, 0, -nh % mult))
        return x.contiguous(memory_format=torch.channels_last), w / nw, h / nh

    @torch.inference_mode()
    def detect(self, image: np.ndarray) -> list[BoxDetection]:
        """Detections of one image, best first (boxes clipped to the image; empty boxes dropped)."""
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"detect: image must be uint8 HxWx3 RGB, got {image.dtype} {image.shape}")
        t0 = time.perf_counter()
        x, fx, fy = self._input(image)
        if self.flip:
            heat, dist = merge_flipped(*self.net(torch.cat([x, torch.flip(x, dims=[3])])))
        else:
            heat, dist = self.net(x)
        boxes, scores, classes = decode_boxes(heat, dist, self.cfg.stride, self.max_dets, self.min_score)[0]
        h, w = image.shape[:2]
        boxes = boxes * np.array([fx, fy, fx, fy])
        boxes = np.clip(boxes, 0, [w, h, w, h])
        dets = [BoxDetection(self.cfg.obj_ids[int(c)], (float(b[0]), float(b[1]), float(b[2] - b[0]),
                                                         float(b[3] - b[1])), float(s), self.name)
                for b, s, c in zip(boxes, scores, classes) if b[2] > b[0] and b[3] > b[1]]
        self.last_time_s = time.perf_counter() - t0
        return keep_top_k_per_object(dets, self.top_k)


class DetectorSource:
    """A :class:`Detector` as a detection source (``.name``, ``.detections(scene_id, im_id, image)``), limited
    to ``obj_ids`` when given (the detector must know all of them)."""

    def __init__(self, detector: Detector, obj_ids: Sequence[int] | None = None) -> None:
        if obj_ids is not None:
            detector.check_objects(obj_ids)
        self.detector = detector
        self.obj_ids = None if obj_ids is None else set(obj_ids)
        self.name = detector.name

    def detections(self, scene_id: int, im_id: int, image: np.ndarray | None = None) -> list[BoxDetection]:
        if image is None:
            raise ValueError(f"{self.name}: detections of scene {scene_id} image {im_id} need the image")
        dets = self.detector.detect(image)
        return [d for d in dets if self.obj_ids is None or d.obj_id in self.obj_ids]


def detect_split(detector: Detector, split: BopSplit, keys: Sequence[tuple[int, int]],
                 obj_ids: Sequence[int] | None = None) -> tuple[list[Detection], int]:
    """The detector on each (scene_id, im_id) of ``keys``: BOP 2023 detections (with each image's detector time)
    of ``obj_ids`` (all the detector's when None), and the number of images without any."""
    wanted = set(detector.obj_ids if obj_ids is None else obj_ids)
    dets: list[Detection] = []
    empty = 0
    for scene_id, im_id in keys:
        found = [d for d in detector.detect(split.scene(scene_id).read_rgb(im_id)) if d.obj_id in wanted]
        empty += not found
        dets += [Detection(scene_id, im_id, d.obj_id, d.score, d.bbox, time=detector.last_time_s) for d in found]
    return dets, empty
