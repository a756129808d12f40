"""The BOP 2024 6D detection task (test_targets_bop24.json): mAP over MSSD and MSPD thresholds.

The rules, as the bop_toolkit's ``eval_bop24_pose.py`` / ``score.calc_pose_detection_scores`` apply them:
the identities of the objects in a test image are not given, so every GT instance of the image counts; at most
100 estimates per image (the highest scored) are kept. Per object and threshold, estimates are matched per image
greedily by decreasing score, each to the unmatched GT of its object with the lowest error below the threshold.
An estimate matched to a GT under 10 % visible is dropped (neither true nor false positive), and such GTs are not
in the recall's denominator, matched or not: the toolkit's ``calc_pose_detection_scores`` drops those matches
and counts only the GTs at or above 10 % visible, and so do we (the scores agree). AP is COCO's
101-point interpolated precision; mAP of an error type = the mean over objects with GT instances of the mean AP
over its thresholds (MSSD 0.05 ... 0.50 x diameter, MSPD 5 ... 50 px x 640 / width); ``bop24_mAP`` = the mean
of the MSSD and MSPD mAPs.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hccepose.bop import BopDataset, ImageTarget, PoseResult
from hccepose.evaluate import pose_errors
from hccepose.evaluate.matching import MSPD_THETAS, MSSD_THETAS

#: GT instances under this visible fraction are ignored
VISIB_GT_MIN = 0.1
#: estimates kept per image (the highest scored), as the toolkit does for all but XYZ-IBD
MAX_ESTIMATES_PER_IMAGE = 100
#: COCO's recall points
RECALL_POINTS = np.linspace(0.0, 1.0, 101)


@dataclass
class ImageObjectErrors:
    """All estimates of one object in one test image against all its GT instances there.

    ``scores`` (n_est,); ``mssd`` and ``mspd`` (n_est, n_gt), ``mspd`` already scaled by 640 / image width;
    ``gt_visib`` (n_gt,) the GT instances' visib_fract.
    """

    scene_id: int
    im_id: int
    obj_id: int
    diameter: float
    scores: np.ndarray
    mssd: np.ndarray
    mspd: np.ndarray
    gt_visib: np.ndarray


def keep_top_per_image(items: Sequence[ImageObjectErrors], limit: int = MAX_ESTIMATES_PER_IMAGE
                       ) -> list[ImageObjectErrors]:
    """The ``limit`` highest-scored estimates of each image (over all its objects); the rest are dropped."""
    by_image: dict[tuple[int, int], list[int]] = defaultdict(list)
    for k, it in enumerate(items):
        by_image[(it.scene_id, it.im_id)].append(k)
    keep: dict[int, list[int]] = {k: [] for k in range(len(items))}
    for ks in by_image.values():
        ranked = sorted(((-float(s), k, i) for k in ks for i, s in enumerate(items[k].scores)))[:limit]
        for _, k, i in ranked:
            keep[k].append(i)
    out = []
    for k, it in enumerate(items):
        rows = np.array(sorted(keep[k]), dtype=int)
        shape = (len(it.scores), len(it.gt_visib))
        out.append(ImageObjectErrors(it.scene_id, it.im_id, it.obj_id, it.diameter, np.asarray(it.scores)[rows],
                                     np.asarray(it.mssd, float).reshape(shape)[rows],
                                     np.asarray(it.mspd, float).reshape(shape)[rows], it.gt_visib))
    return out


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    """COCO's AP: the precision envelope (best precision at any higher recall) read at 101 recall points."""
    mrec = np.concatenate(([0.0], recall, [1.0]))
    mpre = np.concatenate(([0.0], precision, [0.0]))
    mpre[:-1] = np.maximum.accumulate(mpre[:-1][::-1])[::-1]
    return float(np.mean([mpre[mrec >= r].max() for r in RECALL_POINTS]))


def _image_outcomes(errors: np.ndarray, scores: np.ndarray, visib: np.ndarray, threshold: float,
                    visib_min: float) -> tuple[list[tuple[float, bool]], int]:
    """Greedy matching in one image: (score, true positive?) of each estimate that counts, and the GT
    instances in the recall's denominator."""
    order = np.argsort(-scores, kind="stable")
    taken = np.zeros(len(visib), bool)
    counted = []
    for i in order:
        row = np.where(taken | ~(errors[i] < threshold), np.inf, errors[i]) if len(visib) else np.zeros(0)
        j = int(np.argmin(row)) if row.size else -1
        if j >= 0 and np.isfinite(row[j]):
            taken[j] = True
            if visib[j] >= visib_min:
                counted.append((float(scores[i]), True))
        else:
            counted.append((float(scores[i]), False))
    return counted, int(np.sum(visib >= visib_min))


def object_ap(items: Sequence[ImageObjectErrors], table: str, threshold: float,
              visib_min: float = VISIB_GT_MIN) -> tuple[float, int]:
    """AP of one object's estimates at one threshold (``table`` mssd or mspd, the threshold absolute), and the
    number of GT instances it is measured against."""
    outcomes: list[tuple[float, bool]] = []
    n_gt = 0
    for it in items:
        counted, denominator = _image_outcomes(getattr(it, table), np.asarray(it.scores, float),
                                               np.asarray(it.gt_visib, float), threshold, visib_min)
        outcomes += counted
        n_gt += denominator
    if n_gt == 0:
        return float("nan"), 0
    outcomes.sort(key=lambda o: -o[0])
    tp = np.cumsum([o[1] for o in outcomes], dtype=float)
    fp = np.cumsum([not o[1] for o in outcomes], dtype=float)
    precision = np.divide(tp, tp + fp, out=np.zeros_like(tp), where=(tp + fp) > 0)
    return average_precision(tp / n_gt, precision), n_gt


def bop24_scores(items: Sequence[ImageObjectErrors], visib_min: float = VISIB_GT_MIN,
                 max_per_image: int = MAX_ESTIMATES_PER_IMAGE) -> dict:
    """``mAP_MSSD``, ``mAP_MSPD``, ``bop24_mAP`` and ``per_object`` {obj_id: {mAP_MSSD, mAP_MSPD, instances}}
    (objects without a GT instance in the test images are left out, as the toolkit does)."""
    by_obj: dict[int, list[ImageObjectErrors]] = defaultdict(list)
    for it in keep_top_per_image(items, max_per_image):
        by_obj[it.obj_id].append(it)
    per_object: dict[int, dict] = {}
    for obj_id, group in sorted(by_obj.items()):
        diameter = group[0].diameter
        mssd = [object_ap(group, "mssd", th * diameter, visib_min) for th in MSSD_THETAS]
        mspd = [object_ap(group, "mspd", th, visib_min) for th in MSPD_THETAS]
        if mssd[0][1] == 0 and mspd[0][1] == 0:
            continue
        per_object[obj_id] = {"mAP_MSSD": float(np.mean([a for a, _ in mssd])),
                              "mAP_MSPD": float(np.mean([a for a, _ in mspd])), "instances": mssd[0][1]}
    if not per_object:
        return {"mAP_MSSD": float("nan"), "mAP_MSPD": float("nan"), "bop24_mAP": float("nan"), "per_object": {}}
    m_mssd = float(np.mean([v["mAP_MSSD"] for v in per_object.values()]))
    m_mspd = float(np.mean([v["mAP_MSPD"] for v in per_object.values()]))
    return {"mAP_MSSD": m_mssd, "mAP_MSPD": m_mspd, "bop24_mAP": (m_mssd + m_mspd) / 2, "per_object": per_object}


def compute_image_errors(dataset: BopDataset, split: str, results: Sequence[PoseResult],
                         targets: Sequence[ImageTarget] | None = None,
                         max_per_image: int = MAX_ESTIMATES_PER_IMAGE) -> list[ImageObjectErrors]:
    """MSSD / MSPD tables of every object in every target image (default: the dataset's test_targets_bop24.json
    images of this split): the image's ``max_per_image`` highest-scored estimates against all its GT instances."""
    from hccepose.evaluate.runner import load_object_models

    bop_split = dataset.split(split)
    scene_ids = set(bop_split.scene_ids)
    given = list(dataset.image_targets if targets is None else targets)
    targets = [t for t in given if t.scene_id in scene_ids]
    if not targets:
        raise ValueError(f"{dataset.root}: no 6D detection target image lies in split {split!r} (the targets "
                         f"name scenes {sorted({t.scene_id for t in given})})")
    by_image: dict[tuple[int, int], list[PoseResult]] = defaultdict(list)
    for r in results:
        by_image[(r.scene_id, r.im_id)].append(r)
    gt_objects = {g.obj_id for t in targets for g in bop_split.scene(t.scene_id).gt(t.im_id)}
    models = load_object_models(dataset, sorted(gt_objects))
    out = []
    for t in targets:
        scene = bop_split.scene(t.scene_id)
        gts, infos = scene.gt(t.im_id), scene.gt_info(t.im_id)
        ests = sorted(by_image.get((t.scene_id, t.im_id), []), key=lambda r: -r.score)[:max_per_image]
        K = scene.camera(t.im_id).K
        size = scene.image_size(t.im_id)
        width = size[0] if size is not None else scene.read_rgb(t.im_id).shape[1]
        for obj_id in sorted({g.obj_id for g in gts} | {e.obj_id for e in ests}):
            mine = [e for e in ests if e.obj_id == obj_id]
            cols = [(g, i) for g, i in zip(gts, infos) if g.obj_id == obj_id]
            mssd, mspd = np.zeros((len(mine), len(cols))), np.zeros((len(mine), len(cols)))
            for a, e in enumerate(mine):
                for b, (g, _) in enumerate(cols):
                    model = models[obj_id]
                    d3, d2 = pose_errors.mssd_mspd(e.R, e.t, g.R, g.t, K, model.points, model.symmetries)
                    mssd[a, b], mspd[a, b] = d3, d2 * 640.0 / width
            diameter = models[obj_id].diameter if obj_id in models else float("nan")
            out.append(ImageObjectErrors(t.scene_id, t.im_id, obj_id, diameter, np.array([e.score for e in mine]),
                                         mssd, mspd, np.array([i.visib_fract for _, i in cols])))
    return out
