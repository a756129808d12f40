"""Where 2D boxes come from: BOP/COCO detection files, the GT boxes (the oracle), or a trained detector.

Every source yields :class:`BoxDetection` records per image; a detector plugs in by implementing
:class:`DetectionSource` (``detections(scene_id, im_id, image) -> list[BoxDetection]``).
"""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from hccepose.bop import BopSplit, load_detections

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BoxDetection:
    """One 2D detection: object id, BOP box [x, y, w, h] (pixels), score, and where it came from."""

    obj_id: int
    bbox: tuple[float, float, float, float]
    score: float = 1.0
    source: str = "detector"


class DetectionSource(Protocol):
    name: str

    def detections(self, scene_id: int, im_id: int, image: np.ndarray | None = None) -> list[BoxDetection]: ...


class DetectionFile:
    """A BOP 2022+ / COCO-style detection JSON (scene_id, image_id, category_id, bbox, score, time)."""

    def __init__(self, path: str | Path, obj_ids: Sequence[int] | None = None, min_score: float = 0.0,
                 top_k_per_object: int | None = None):
        self.name = f"file:{Path(path).name}"
        self.path = Path(path)
        self._by_image: dict[tuple[int, int], list[BoxDetection]] = defaultdict(list)
        dets = load_detections(path)
        self.n_total, self.n_other_objects = len(dets), 0
        self._served: set[tuple[int, int]] = set()
        for det in dets:
            if obj_ids is not None and det.category_id not in obj_ids:
                self.n_other_objects += 1
                continue
            if det.score < min_score:
                continue
            if det.bbox[2] <= 0 or det.bbox[3] <= 0:
                continue
            box = tuple(float(v) for v in det.bbox)
            self._by_image[(det.scene_id, det.image_id)].append(
                BoxDetection(det.category_id, box, float(det.score), self.name)
            )
        self.top_k = top_k_per_object
        self.n_kept = sum(len(v) for v in self._by_image.values())
        if self.n_total and not self.n_kept:
            log.warning("%s: none of its %d detections is usable (%d are of objects other than %s, the rest "
                        "below the score threshold or with an empty box): no estimates will be made",
                        self.path, self.n_total, self.n_other_objects, sorted(obj_ids or []))

    def report_unmatched(self) -> None:
        """Warn (with the counts) when no detection fell on any image that was processed."""
        if self.n_kept and not self._served:
            log.warning("%s: none of its %d usable detections is on an image that was processed (scene_id/"
                        "image_id match no target image of the split)", self.path, self.n_kept)

    def detections(self, scene_id: int, im_id: int, image: np.ndarray | None = None) -> list[BoxDetection]:
        if (scene_id, im_id) in self._by_image:
            self._served.add((scene_id, im_id))
        dets = sorted(self._by_image.get((scene_id, im_id), []), key=lambda d: -d.score)
        if self.top_k is None:
            return dets
        kept: dict[int, int] = defaultdict(int)
        out = []
        for d in dets:
            if kept[d.obj_id] < self.top_k:
                kept[d.obj_id] += 1
                out.append(d)
        return out


class GTBoxes:
    """The oracle: bbox_visib of the GT instances from scene_gt_info (score 1). Labelled ``gt-oracle``."""

    name = "gt-oracle"

    def __init__(self, split: BopSplit, obj_ids: Sequence[int] | None = None, min_visib_fract: float = 0.1):
        self.split = split
        self.obj_ids = None if obj_ids is None else set(obj_ids)
        self.min_visib_fract = min_visib_fract

    def detections(self, scene_id: int, im_id: int, image: np.ndarray | None = None) -> list[BoxDetection]:
        scene = self.split.scene(scene_id)
        out = []
        for gt, info in zip(scene.gt(im_id), scene.gt_info(im_id)):
            if self.obj_ids is not None and gt.obj_id not in self.obj_ids:
                continue
            if info.visib_fract < self.min_visib_fract or info.bbox_visib[2] <= 0 or info.bbox_visib[3] <= 0:
                continue
            out.append(BoxDetection(gt.obj_id, tuple(float(v) for v in info.bbox_visib), 1.0, self.name))
        return out
