"""Coordinate accuracy: share of predicted front/back object coordinates within p % of the diameter of the GT.

The predictor saves, per estimate, the decoded maps of its crop (see :func:`save_coordinate_maps`); the GT maps
are rendered at the same crop under the symmetry-canonical label pose, the frame the network learns.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hccepose.bop import BopDataset
from hccepose.bop.coordinate_maps import load_coordinate_maps
from hccepose.mesh import Mesh
from hccepose.render import render_labels

log = logging.getLogger(__name__)

THRESHOLDS_PERCENT = (2, 5, 10)


def coordinate_accuracy(
    dataset: BopDataset, split: str, maps_dir: Path, meshes: dict[int, Mesh], infos: dict
) -> dict[str, dict[str, float]]:
    """Accuracy per surface and threshold, overall and per object, over pixels where both the prediction's
    mask and the GT silhouette are set. Each map is compared with the GT instance of its object whose
    projected centre is nearest to the crop centre."""
    hits: dict[int, dict[str, np.ndarray]] = {}
    counts: dict[int, int] = {}
    bop_split = dataset.split(split)
    files = sorted(Path(maps_dir).glob("*.npz"))
    if not files:
        log.warning("%s: no coordinate-maps files (*.npz): the coords block is empty (null)", maps_dir)
    unmatched = 0
    for path in files:
        maps = load_coordinate_maps(path)
        if maps.scene_id not in bop_split.scene_ids or maps.im_id not in bop_split.scene(maps.scene_id).image_ids:
            unmatched += 1
            continue
        scene = bop_split.scene(maps.scene_id)
        gts = [gt for gt in scene.gt(maps.im_id) if gt.obj_id == maps.obj_id]
        if not gts or maps.obj_id not in meshes:
            unmatched += 1
            continue
        K = scene.camera(maps.im_id).K
        centres = [(K @ gt.t)[:2] / (K @ gt.t)[2] for gt in gts]
        gt = gts[int(np.argmin([np.hypot(c[0] - maps.crop.cx, c[1] - maps.crop.cy) for c in centres]))]
        info = infos[maps.obj_id]
        labels = render_labels(meshes[maps.obj_id], info, K, gt.R, gt.t, maps.crop, maps.mask.shape[0])
        valid = maps.mask & labels.mask
        n = int(valid.sum())
        if n == 0:
            continue
        obj_hits = hits.setdefault(maps.obj_id, {"front": np.zeros(3), "back": np.zeros(3)})
        surfaces = (("front", maps.front_xyz, labels.front_xyz), ("back", maps.back_xyz, labels.back_xyz))
        for surface, pred, true in surfaces:
            err = np.linalg.norm(pred[valid] - true[valid], axis=1)
            obj_hits[surface] += [np.count_nonzero(err < p / 100.0 * info.diameter) for p in THRESHOLDS_PERCENT]
        counts[maps.obj_id] = counts.get(maps.obj_id, 0) + n

    if files and unmatched == len(files):
        log.warning("%s: none of its %d coordinate maps matches a GT instance of split %s (scene, image, "
                    "object): the coords block is empty (null)", maps_dir, len(files), split)

    def block(obj_ids: Sequence[int]) -> dict[str, float]:
        total = sum(counts[o] for o in obj_ids)
        out = {}
        for surface in ("front", "back"):
            summed = sum((hits[o][surface] for o in obj_ids), np.zeros(3))
            for p, value in zip(THRESHOLDS_PERCENT, summed):
                out[f"{surface}_{p}"] = float(value / total) if total else float("nan")
        return out

    return {"overall": block(list(hits)), "per_object": {str(o): block([o]) for o in sorted(hits)}}
