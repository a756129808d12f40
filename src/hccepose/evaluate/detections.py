"""COCO box AP of 2D detections on a BOP split (pycocotools), overall and per object.

:func:`detection_scores` is what ``hccepose detector eval`` and the demo report: BOP's 2D detection task
(:mod:`hccepose.evaluate.coco2d`: modal boxes of the visible masks at the top level, ``box_type`` naming them;
``bbox_amodal`` and, for detections with masks, ``segm`` beside; ``leaderboard`` names ``bbox_amodal``, the
block the BOP 2D detection leaderboard scores) and, as ``bbox_visib``, the earlier figure below.

:func:`coco_box_ap` (the ``bbox_visib`` figure): the ground truth is every GT instance's ``bbox_visib``
(scene_gt_info, no + 1 in the width) of the evaluated objects; instances
visible less than ``min_visib_fract`` (BOP: 0.1) are marked ``iscrowd``, so that a detection on them is neither
a hit nor a false positive. Detections of other objects, or on images outside the evaluated set, are skipped
with one logged warning giving their count. AP is the mean over IoU 0.50:0.95 (COCO's 101-point precision,
all areas, 100 detections per image); AP50 / AP75 at a single IoU.
"""

from __future__ import annotations

import contextlib
import io
import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from hccepose.bop import BopSplit, Detection

log = logging.getLogger(__name__)

LEADERBOARD_KEY = "bbox_amodal"
"""The block whose AP the BOP 2D detection leaderboard reports: the toolkit's ``eval_bop22_coco.py`` and
``calc_gt_coco.py`` default to ``bbox_type`` "amodal" (``scene_gt_coco.json``, boxes of the full masks)."""


@dataclass
class DetectionScores:
    """AP / AP50 / AP75 overall and per object id, with the counts behind them."""

    AP: float
    AP50: float
    AP75: float
    n_images: int
    n_gt: int
    n_detections: int
    per_object: dict[int, dict[str, float]] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"AP": self.AP, "AP50": self.AP50, "AP75": self.AP75, "n_images": self.n_images, "n_gt": self.n_gt,
                "n_detections": self.n_detections, "per_object": {str(k): v for k, v in self.per_object.items()},
                "skipped": dict(self.skipped)}


@dataclass
class GTImage:
    """The GT boxes of one image: [x, y, w, h] per instance, its obj_id and whether it is ignored."""

    scene_id: int
    im_id: int
    boxes: list[tuple[float, float, float, float]]
    obj_ids: list[int]
    ignored: list[bool]


def detection_scores(split: BopSplit, detections: Sequence[Detection], images: Iterable[tuple[int, int]],
                     obj_ids: Sequence[int] | None = None, min_visib_fract: float = 0.1,
                     with_segm: bool | None = None) -> dict:
    """BOP 2D detection scores of ``detections`` on ``images``: AP / AP50 / AP75 / per_object / n_gt of the modal
    boxes (``box_type`` "modal"), n_images, n_detections, skipped; ``bbox_amodal`` (with ``mask/``), ``segm`` (for
    detections with masks, or ``with_segm``), ``bbox_visib`` (:func:`coco_box_ap` against scene_gt_info's
    ``bbox_visib``) and ``leaderboard``: the name of the block to compare with the BOP 2D detection
    leaderboard (:data:`LEADERBOARD_KEY`; None without ``mask/``, as no block is then scored its way)."""
    from hccepose.evaluate.coco2d import bop_2d_scores

    images = sorted(set(images))
    old = coco_box_ap(split_gt_boxes(split, obj_ids, min_visib_fract, images), detections, obj_ids).to_dict()
    cats = [int(c) for c in old["per_object"]]
    bop = bop_2d_scores(split, detections, images, cats, min_visib_fract, with_segm)
    modal = bop.pop("bbox_modal")
    out = {"AP": modal["AP"], "AP50": modal["AP50"], "AP75": modal["AP75"], "box_type": "modal",
           "n_images": len(images), "n_gt": modal["n_gt"], "n_ignored": modal["n_ignored"],
           "n_detections": modal["n_detections"], "per_object": modal["per_object"], "skipped": old["skipped"]}
    for key, block in bop.items():
        out[key] = {k: block[k] for k in ("AP", "AP50", "AP75", "n_gt", "n_ignored", "per_object")}
    out["bbox_visib"] = {k: old[k] for k in ("AP", "AP50", "AP75", "n_gt", "per_object")}
    out["leaderboard"] = LEADERBOARD_KEY if LEADERBOARD_KEY in out else None
    return out


def split_gt_boxes(split: BopSplit, obj_ids: Sequence[int] | None = None, min_visib_fract: float = 0.1,
                   images: Iterable[tuple[int, int]] | None = None) -> list[GTImage]:
    """The GT boxes of the split's images (all, or the (scene_id, im_id) pairs of ``images``)."""
    wanted = None if obj_ids is None else set(obj_ids)
    keys = sorted(set(images)) if images is not None else [
        (s.scene_id, i) for s in split.scenes() if s.has_gt for i in s.image_ids]
    out = []
    for scene_id, im_id in keys:
        scene = split.scene(scene_id)
        img = GTImage(scene_id, im_id, [], [], [])
        for gt, info in zip(scene.gt(im_id), scene.gt_info(im_id)):
            if (wanted is not None and gt.obj_id not in wanted) or info.bbox_visib[2] <= 0 or info.bbox_visib[3] <= 0:
                continue
            img.boxes.append(tuple(float(v) for v in info.bbox_visib))
            img.obj_ids.append(int(gt.obj_id))
            img.ignored.append(bool(info.visib_fract < min_visib_fract))
        out.append(img)
    return out


def _quiet(fn, *args):  # noqa: ANN001, ANN202 (pycocotools prints progress to stdout)
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args)


def _ap_from_precision(precision: np.ndarray) -> tuple[float, float, float]:
    """(AP 0.50:0.95, AP50, AP75) from a COCOeval precision block [T, R, ...]; 0 where nothing is defined."""
    def mean(p: np.ndarray) -> float:
        p = p[p > -1]
        return float(p.mean()) if p.size else 0.0
    return mean(precision), mean(precision[0]), mean(precision[5])


def coco_box_ap(gt_images: Sequence[GTImage], detections: Sequence[Detection],
                obj_ids: Sequence[int] | None = None) -> DetectionScores:
    """COCO box AP of ``detections`` against ``gt_images`` (from :func:`split_gt_boxes`). ``obj_ids``: the
    categories scored (default: those of the GT); detections of others are skipped with a warning."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    cats = sorted(set(obj_ids) if obj_ids is not None else {o for g in gt_images for o in g.obj_ids})
    image_ids = {(g.scene_id, g.im_id): n + 1 for n, g in enumerate(gt_images)}
    anns = []
    for g in gt_images:
        for box, obj, ign in zip(g.boxes, g.obj_ids, g.ignored):
            if obj in cats:
                anns.append({"id": len(anns) + 1, "image_id": image_ids[(g.scene_id, g.im_id)], "category_id": obj,
                             "bbox": list(box), "area": box[2] * box[3], "iscrowd": int(ign), "ignore": int(ign)})
    results, skipped = [], {"unknown_category": 0, "image_not_evaluated": 0}
    for d in detections:
        if d.category_id not in cats:
            skipped["unknown_category"] += 1
        elif (d.scene_id, d.image_id) not in image_ids:
            skipped["image_not_evaluated"] += 1
        else:
            results.append({"image_id": image_ids[(d.scene_id, d.image_id)], "category_id": int(d.category_id),
                            "bbox": [float(v) for v in d.bbox], "score": float(d.score)})
    for what, n in skipped.items():
        if n:
            log.warning("%d detections skipped (%s; scored objects %s)", n, what.replace("_", " "), cats)
    n_gt = sum(1 for a in anns if not a["iscrowd"])
    scores = DetectionScores(0.0, 0.0, 0.0, len(image_ids), n_gt, len(results), skipped=skipped)
    scores.per_object = {c: {"AP": 0.0, "AP50": 0.0, "AP75": 0.0, "n_gt": sum(
        1 for a in anns if a["category_id"] == c and not a["iscrowd"])} for c in cats}
    if not results or not anns:
        return scores
    gt = COCO()
    gt.dataset = {"images": [{"id": i} for i in image_ids.values()], "annotations": anns,
                  "categories": [{"id": c} for c in cats]}
    _quiet(gt.createIndex)
    dt = _quiet(gt.loadRes, results)
    ev = COCOeval(gt, dt, iouType="bbox")
    _quiet(ev.evaluate)
    _quiet(ev.accumulate)
    precision = ev.eval["precision"][:, :, :, 0, -1]  # [T, R, K] at area "all", maxDets 100
    scores.AP, scores.AP50, scores.AP75 = _ap_from_precision(precision)
    for k, c in enumerate(ev.params.catIds):
        ap, ap50, ap75 = _ap_from_precision(precision[:, :, k])
        scores.per_object[c].update({"AP": ap, "AP50": ap50, "AP75": ap75})
    return scores
