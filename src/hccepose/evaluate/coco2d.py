"""BOP's 2D detection and 2D segmentation tasks: COCO AP (pycocotools) of boxes or masks against BOP's COCO
ground truth, as the bop_toolkit's ``eval_bop22_coco.py`` computes it.

The ground truth of each scene is its ``scene_gt_coco.json`` (amodal boxes, the toolkit's default) or
``scene_gt_coco_modal.json`` (modal boxes) when the scene has one, else built from the masks by the same rule
(:func:`hccepose.bop.coco_gt.annotations_from_masks`: boxes x_max - x_min + 1 wide, the segmentation of
``mask_visib``, ``ignore`` where visib_fract < 0.1). Only the evaluated images are scored (the targets' images).
An ``ignore`` instance is neither a hit nor a miss: a detection matched to it counts as neither, as the toolkit's
fork of pycocotools does (its default ``COCOAPI_ISCROWD_AS_IGNORE=0``: the annotation's own ``ignore`` flag is kept
and ``iscrowd`` keeps its crowd meaning, where stock pycocotools overwrites ``ignore`` with ``iscrowd``). AP is the
mean over IoU 0.50:0.95 of COCO's 101-point precision (all areas, 100 detections per image and object), AP50 /
AP75 at one IoU; an object without a counted instance is left out of the mean.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterable, Sequence

import numpy as np

from hccepose.bop import BopSplit, Detection
from hccepose.bop.coco_gt import BOX_TYPES, COCO_IGNORE_BELOW, annotations_from_masks, coco_gt_path, load_scene_gt_coco

IOU_TYPES = ("bbox", "segm")


def _quiet(fn, *args):  # noqa: ANN001, ANN202 (pycocotools prints progress to stdout)
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args)


def coco_ground_truth(split: BopSplit, images: Iterable[tuple[int, int]], box_type: str = "amodal",
                      obj_ids: Sequence[int] | None = None, ignore_below: float = COCO_IGNORE_BELOW) -> dict:
    """A COCO ground-truth dataset of the (scene_id, im_id) ``images``: ``images`` (COCO id n + 1 in the sorted
    order of the keys, with ``scene_id`` / ``im_id``), ``annotations`` (only of ``obj_ids`` when given) and
    ``categories``. A scene's toolkit file is used for the images it lists (unless ``ignore_below`` is not BOP's
    0.1: then every image is built from its masks with that threshold)."""
    if box_type not in BOX_TYPES:
        raise ValueError(f"box type must be one of {BOX_TYPES}, got {box_type!r}")
    wanted = None if obj_ids is None else {int(o) for o in obj_ids}
    keys = sorted(set(images))
    files: dict[int, object] = {}
    coco_images, annotations, cats = [], [], set()
    for n, (scene_id, im_id) in enumerate(keys):
        scene = split.scene(scene_id)
        if scene_id not in files:
            path = coco_gt_path(scene, box_type)
            files[scene_id] = load_scene_gt_coco(path) if path.is_file() and ignore_below == COCO_IGNORE_BELOW \
                else None
        coco = files[scene_id]
        if coco is not None and im_id in coco.images:
            anns = coco.annotations.get(im_id, [])
        else:
            anns = annotations_from_masks(scene, im_id, box_type, ignore_below)
        size = scene.image_size(im_id)
        width, height = size if size is not None else scene.read_rgb(im_id).shape[1::-1]
        coco_images.append({"id": n + 1, "scene_id": scene_id, "im_id": im_id, "width": int(width),
                            "height": int(height)})
        for a in anns:
            if wanted is not None and a.category_id not in wanted:
                continue
            cats.add(a.category_id)
            annotations.append({"id": len(annotations) + 1, "image_id": n + 1, "category_id": a.category_id,
                                "bbox": [float(v) for v in a.bbox], "area": float(a.area), "iscrowd": int(a.iscrowd),
                                "ignore": int(a.ignore), "bop_ignore": int(a.ignore), "segmentation": a.segmentation})
    categories = sorted(wanted) if wanted is not None else sorted(cats)
    return {"images": coco_images, "annotations": annotations, "categories": [{"id": c} for c in categories]}


def _coco_eval_class():
    from pycocotools.cocoeval import COCOeval

    class BopCOCOeval(COCOeval):
        """COCOeval keeping each GT's own ignore flag (``bop_ignore``), as the toolkit's pycocotools fork does."""

        def _prepare(self) -> None:
            super()._prepare()
            for gts in self._gts.values():
                for g in gts:
                    g["ignore"] = int(g.get("bop_ignore", 0))

    return BopCOCOeval


def _ap(precision: np.ndarray) -> tuple[float, float, float]:
    """(AP 0.50:0.95, AP50, AP75) of a precision block [T, R, ...]; NaN where nothing is defined (-1)."""
    def mean(p: np.ndarray) -> float:
        p = p[p > -1]
        return float(p.mean()) if p.size else float("nan")
    return mean(precision), mean(precision[0]), mean(precision[5])


def coco_ap(gt: dict, detections: Sequence[Detection], iou_type: str) -> dict:
    """AP / AP50 / AP75 overall and ``per_object`` {obj_id: {AP, AP50, AP75, n_gt}} of ``detections`` against
    ``gt`` (:func:`coco_ground_truth`), with ``n_gt`` (instances counted), ``n_ignored`` and ``n_detections``
    (those scored: of the gt's images and categories, with a segmentation for ``segm``). No detection: AP 0."""
    from pycocotools.coco import COCO

    if iou_type not in IOU_TYPES:
        raise ValueError(f"iou type must be one of {IOU_TYPES}, got {iou_type!r}")
    index = {(im["scene_id"], im["im_id"]): im["id"] for im in gt["images"]}
    cats = [c["id"] for c in gt["categories"]]
    results = []
    for d in detections:
        key = (d.scene_id, d.image_id)
        if key not in index or d.category_id not in cats or (iou_type == "segm" and d.segmentation is None):
            continue
        r = {"image_id": index[key], "category_id": int(d.category_id), "score": float(d.score),
             "bbox": [float(v) for v in d.bbox]}
        if d.segmentation is not None:
            r["segmentation"] = dict(d.segmentation)
        results.append(r)
    counted = [a for a in gt["annotations"] if not a["bop_ignore"]]
    out = {"AP": 0.0, "AP50": 0.0, "AP75": 0.0, "n_gt": len(counted),
           "n_ignored": len(gt["annotations"]) - len(counted), "n_detections": len(results),
           "per_object": {str(c): {"AP": 0.0, "AP50": 0.0, "AP75": 0.0,
                                   "n_gt": sum(a["category_id"] == c for a in counted)} for c in cats}}
    if not counted:
        nan = float("nan")
        return {**out, "AP": nan, "AP50": nan, "AP75": nan,
                "per_object": {k: {**v, "AP": nan, "AP50": nan, "AP75": nan} for k, v in out["per_object"].items()}}
    if not results:
        return out
    coco_gt = COCO()
    coco_gt.dataset = {k: [dict(v) for v in vs] for k, vs in gt.items()}
    _quiet(coco_gt.createIndex)
    coco_dt = _quiet(coco_gt.loadRes, results)
    ev = _coco_eval_class()(coco_gt, coco_dt, iou_type)
    ev.params.imgIds = sorted(coco_gt.getImgIds())
    ev.params.catIds = cats
    _quiet(ev.evaluate)
    _quiet(ev.accumulate)
    precision = ev.eval["precision"][:, :, :, 0, -1]  # [T, R, K] at area "all", 100 detections
    out["AP"], out["AP50"], out["AP75"] = _ap(precision)
    for k, c in enumerate(ev.params.catIds):
        ap, ap50, ap75 = _ap(precision[:, :, k])
        out["per_object"][str(c)].update({"AP": ap, "AP50": ap50, "AP75": ap75})
    return out


def has_full_masks(split: BopSplit, images: Iterable[tuple[int, int]]) -> bool:
    """True when every GT instance of the images has its full mask (``mask/``), which amodal boxes need."""
    for scene_id, im_id in set(images):
        scene = split.scene(scene_id)
        if not scene.gt_coco_path.is_file() and not all(
                scene.mask_path(im_id, g).is_file() for g in range(len(scene.gt(im_id)))):
            return False
    return True


def bop_2d_scores(split: BopSplit, detections: Sequence[Detection], images: Iterable[tuple[int, int]],
                  obj_ids: Sequence[int] | None = None, ignore_below: float = COCO_IGNORE_BELOW,
                  with_segm: bool | None = None) -> dict:
    """The BOP 2D task scores of ``detections`` on ``images``: ``bbox_modal`` (boxes of the visible masks),
    ``bbox_amodal`` (boxes of the full masks; absent without ``mask/``) and ``segm`` (with ``with_segm``; None:
    when a detection carries a segmentation), each a :func:`coco_ap` dict."""
    images = sorted(set(images))
    out = {"bbox_modal": coco_ap(coco_ground_truth(split, images, "modal", obj_ids, ignore_below), detections,
                                 "bbox")}
    amodal_gt = coco_ground_truth(split, images, "amodal", obj_ids, ignore_below) \
        if has_full_masks(split, images) else None
    if amodal_gt is not None:
        out["bbox_amodal"] = coco_ap(amodal_gt, detections, "bbox")
    if with_segm or (with_segm is None and any(d.segmentation is not None for d in detections)):
        gt = amodal_gt if amodal_gt is not None else coco_ground_truth(split, images, "modal", obj_ids, ignore_below)
        out["segm"] = coco_ap(gt, detections, "segm")
    return out
