"""Where predict's boxes come from: one source per run (the GT oracle, a detection file, or a detector run in the
same process), the BOP19 selection of a targets file, the images a split's targets name, and the boxes file of
the image mode."""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hccepose.bop import BopDataset, BopSplit, Detection, TestTarget, load_test_targets
from hccepose.bop.targets import check_targets_exist
from hccepose.config import ConfigError
from hccepose.detect.boxes import BoxDetection, DetectionFile, DetectionSource, GTBoxes
from hccepose.detect.files import select_for_targets
from hccepose.inference.config import PredictConfig
from hccepose.inference.estimator import BoxDetector, Estimator


class DetectorBoxes:
    """A detector as the box source of predict: its boxes of ``obj_ids``, at most ``top_k`` per object."""

    def __init__(self, detector: BoxDetector, obj_ids: Sequence[int], min_score: float = 0.0,
                 top_k: int | None = None):
        self.detector, self.obj_ids, self.min_score, self.top_k = detector, set(obj_ids), min_score, top_k
        self.name = detector.name

    def detections(self, scene_id: int, im_id: int, image: np.ndarray | None = None) -> list[BoxDetection]:
        from hccepose.detect.predictor import keep_top_k_per_object

        dets = [d for d in self.detector.detect(image) if d.obj_id in self.obj_ids and d.score >= self.min_score]
        return keep_top_k_per_object(dets, self.top_k)


def given_detector(cfg: PredictConfig, estimator: Estimator | None) -> BoxDetector | None:
    """A given estimator's own detector when ``cfg`` names no box source (else None); ConfigError unless the run
    then has exactly one box source."""
    detector = None
    if estimator is not None and cfg.detector is None and cfg.detections is None and not cfg.gt_boxes:
        detector = estimator.detector
    if sum((cfg.detections is not None, cfg.gt_boxes, cfg.detector is not None or detector is not None)) != 1:
        raise ConfigError("give exactly one box source: detections (a file), gt_boxes or detector (a run)",
                          field="detections")
    return detector


def load_detector_setting(cfg: PredictConfig) -> tuple[BoxDetector | None, dict[str, Any]]:
    """The ``detector`` setting loaded (its default score floor 0.05 unless ``min_score`` is set) and what run.json
    says of it; (None, {}) when it is not set."""
    if cfg.detector is None:
        return None, {}
    from hccepose.detect.checkpoint import checkpoint_path
    from hccepose.detect.export import load_detector

    meta = {"detector_checkpoint": str(checkpoint_path(cfg.detector))}
    return load_detector(cfg.detector, device=cfg.device, min_score=0.05 if cfg.min_score is None else cfg.min_score,
                         top_k=cfg.top_k), meta  # a run folder, detector.pt, or an exported .onnx


def box_source(cfg: PredictConfig, split: BopSplit, obj_ids: Sequence[int], detector: BoxDetector | None
               ) -> DetectionSource:
    """The boxes of each image: the GT's, the detection file's or the detector's (``min_score`` / ``top_k``
    applied to the last two)."""
    if cfg.gt_boxes:
        return GTBoxes(split, obj_ids)
    if cfg.detections is not None:
        return DetectionFile(cfg.detections, obj_ids, min_score=cfg.min_score or 0.0, top_k_per_object=cfg.top_k)
    return DetectorBoxes(detector, obj_ids, min_score=cfg.min_score or 0.0, top_k=cfg.top_k)


def select_bop19(boxes: Sequence[BoxDetection], scene_id: int, im_id: int,
                 targets: Sequence[TestTarget]) -> list[BoxDetection]:
    """The BOP19 protocol on one image's boxes: per object the ``inst_count`` best-scored (objects that are not a
    target of the image are dropped), best first."""
    as_bop = [Detection(scene_id, im_id, b.obj_id, b.score, b.bbox) for b in boxes]
    back = {id(d): b for d, b in zip(as_bop, boxes)}
    kept = [back[id(d)] for d in select_for_targets(as_bop, targets)]
    return sorted(kept, key=lambda b: -b.score)


def target_images(dataset: BopDataset, split: str, targets_json: str | Path | None, obj_ids: Sequence[int]
                  ) -> tuple[list[tuple[int, int]], dict[tuple[int, int], list[TestTarget]] | None]:
    """(scene_id, im_id) to process and the targets per image: from a targets file (or the dataset's, when it
    covers this split), else every image of the split and no targets (None)."""
    bop_split = dataset.split(split)
    scene_ids = set(bop_split.scene_ids)
    path = Path(targets_json) if targets_json else dataset.root / "test_targets_bop19.json"
    if path.is_file():
        by_image: dict[tuple[int, int], list[TestTarget]] = defaultdict(list)
        targets = load_test_targets(path)
        if targets_json:  # a file the user gave: every target must name a scene, image and model of the dataset
            check_targets_exist(targets, bop_split, set(dataset.models_info), str(path))
        for t in targets:
            if t.obj_id in obj_ids and t.scene_id in scene_ids:
                by_image[(t.scene_id, t.im_id)].append(t)
        if by_image or targets_json:
            return sorted(by_image), dict(by_image)
    return [(s, i) for s in bop_split.scene_ids for i in bop_split.scene(s).image_ids], None


def load_boxes_file(path: str | Path) -> list[BoxDetection]:
    """A JSON list of {obj_id, bbox [x, y, w, h], score?} (or BOP detections with category_id)."""
    try:
        items = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read boxes JSON ({exc})") from exc
    if not isinstance(items, list):
        raise ValueError(f"{path}: boxes file must be a JSON list")
    boxes = []
    for i, item in enumerate(items):
        try:
            obj_id = int(item["obj_id"] if "obj_id" in item else item["category_id"])
            bbox = tuple(float(v) for v in item["bbox"])
            if len(bbox) != 4:
                raise ValueError("bbox must have 4 numbers")
            boxes.append(BoxDetection(obj_id, bbox, float(item.get("score", 1.0)), "given"))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: item {i}: {exc}") from exc
    return boxes
