"""Score a results CSV against a BOP split: build per-target error tables, then BOP19 AR and ADD(-S)."""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hccepose.bop import BopDataset, PoseResult, TestTarget, load_test_targets
from hccepose.bop.models_dir import load_models_dir
from hccepose.core.geometry import FullRotation, full_rotation, symmetry_transforms
from hccepose.evaluate import matching, pose_errors
from hccepose.evaluate.visibility import scores_by_visibility
from hccepose.mesh import Mesh
from hccepose.render import render_object

log = logging.getLogger(__name__)

VSD_DELTA_MM = 15.0
VISIB_GT_MIN = 0.1


@dataclass
class ObjectModel:
    """What the pose errors need of one object: its mesh, eval points, diameter, symmetry transforms."""

    mesh: Mesh
    points: np.ndarray
    diameter: float
    symmetric: bool
    symmetries: tuple[np.ndarray, np.ndarray] | FullRotation  # stacked (S, 3, 3), (S, 3), identity first; or SO(3)


def models_folder(dataset: BopDataset) -> Path:
    """Where the evaluation meshes are: models_eval/ when present, else models/."""
    return dataset.models_eval_dir if dataset.models_eval_dir.is_dir() else dataset.models_dir


def load_object_models(dataset: BopDataset, obj_ids: Sequence[int]) -> dict[int, ObjectModel]:
    """Meshes (models_eval/ when present, else models/) with their models_info symmetries."""
    models_dir = models_folder(dataset)
    meshes, infos = load_models_dir(models_dir)
    out = {}
    for obj_id in obj_ids:
        if obj_id not in meshes:
            raise ValueError(f"object {obj_id} has no model in {models_dir}")
        info = infos[obj_id]
        out[obj_id] = ObjectModel(
            mesh=meshes[obj_id],
            points=meshes[obj_id].vertices,
            diameter=float(info.diameter),
            symmetric=info.is_symmetric,
            symmetries=full_rotation(info) or pose_errors.stack_symmetries(symmetry_transforms(info)),
        )
    return out


def targets_from_gt(dataset: BopDataset, split: str) -> list[TestTarget]:
    """BOP19 targets from the GT: per image and object, the instances with visib_fract >= 0.1."""
    targets = []
    bop_split = dataset.split(split)
    for scene_id in bop_split.scene_ids:
        scene = bop_split.scene(scene_id)
        for im_id in scene.image_ids:
            counts: dict[int, int] = defaultdict(int)
            for gt, info in zip(scene.gt(im_id), scene.gt_info(im_id)):
                if info.visib_fract >= VISIB_GT_MIN:
                    counts[gt.obj_id] += 1
            targets += [TestTarget(scene_id, im_id, obj, n) for obj, n in sorted(counts.items())]
    return targets


def default_targets(dataset: BopDataset, split: str) -> list[TestTarget]:
    """test_targets_bop19.json of the dataset when it lists this split's scenes, else targets from the GT."""
    path = dataset.root / "test_targets_bop19.json"
    scene_ids = set(dataset.split(split).scene_ids)
    if path.is_file():
        targets = [t for t in load_test_targets(path) if t.scene_id in scene_ids]
        if targets:
            return targets
    return targets_from_gt(dataset, split)


def compute_target_errors(
    dataset: BopDataset,
    split: str,
    results: Sequence[PoseResult],
    targets: Sequence[TestTarget] | None = None,
    with_vsd: bool = True,
    progress: bool = True,
) -> list[matching.TargetErrors]:
    """Error tables for every target; estimates of objects/images without a target are ignored."""
    targets = list(default_targets(dataset, split) if targets is None else targets)
    models = load_object_models(dataset, sorted({t.obj_id for t in targets}))
    by_target: dict[tuple[int, int, int], list[PoseResult]] = defaultdict(list)
    for r in results:
        by_target[(r.scene_id, r.im_id, r.obj_id)].append(r)
    bop_split = dataset.split(split)
    check_gt_models(bop_split, targets, dataset)
    target_keys = {(t.scene_id, t.im_id, t.obj_id) for t in targets}
    matched = sum(len(v) for k, v in by_target.items() if k in target_keys)
    if results and matched == 0:
        log.warning("none of the %d results matches one of the %d targets (scene, image, object): every "
                    "target counts as missed; check the split, the object ids and the targets file",
                    len(results), len(targets))
    elif matched < len(results):
        log.info("%d of %d results match no target and are ignored", len(results) - matched, len(results))
    out = []
    for target in tqdm(targets, desc="errors", disable=not progress, unit="target"):
        scene = bop_split.scene(target.scene_id)
        model = models[target.obj_id]
        ests = sorted(by_target.get((target.scene_id, target.im_id, target.obj_id), []), key=lambda r: -r.score)
        ests = ests[: target.inst_count]
        gts = [
            (gt_id, gt, info)
            for gt_id, (gt, info) in enumerate(zip(scene.gt(target.im_id), scene.gt_info(target.im_id)))
            if gt.obj_id == target.obj_id
        ]
        gts = sorted(gts, key=lambda g: -g[2].visib_fract)[: target.inst_count]
        K = scene.camera(target.im_id).K
        depth_test = scene.read_depth(target.im_id) if with_vsd else None
        height, width = depth_test.shape if depth_test is not None else scene.read_rgb(target.im_id).shape[:2]
        shape = (len(ests), len(gts))
        tables = {name: np.zeros(shape) for name in ("mssd", "mspd", "add", "adi")}
        vsd = np.zeros(shape + (len(matching.VSD_TAUS),)) if with_vsd else None
        taus = [tau * model.diameter for tau in matching.VSD_TAUS]
        if with_vsd:  # distance images, each computed once per image / GT / estimate
            scale = pose_errors.distance_scale(K, height, width)
            dist_test = depth_test * scale
            dist_gts = [render_object(model.mesh, K, gt.R, gt.t, width, height).front_depth * scale
                        for _, gt, _ in gts]
        for i, est in enumerate(ests):
            if with_vsd:
                dist_est = render_object(model.mesh, K, est.R, est.t, width, height).front_depth * scale
            for j, (_, gt, _) in enumerate(gts):
                args = (est.R, est.t, gt.R, gt.t)
                mssd, mspd = pose_errors.mssd_mspd(*args, K, model.points, model.symmetries)
                tables["mssd"][i, j], tables["mspd"][i, j] = mssd, mspd * 640.0 / width
                tables["adi"][i, j] = pose_errors.adi(*args, model.points)
                tables["add"][i, j] = tables["adi"][i, j] if model.symmetric else pose_errors.add(*args, model.points)
                if vsd is not None:
                    vsd[i, j] = pose_errors.vsd_from_distances(dist_est, dist_gts[j], dist_test, VSD_DELTA_MM, taus)
        out.append(
            matching.TargetErrors(
                scene_id=target.scene_id,
                im_id=target.im_id,
                obj_id=target.obj_id,
                inst_count=target.inst_count,
                diameter=model.diameter,
                scores=np.array([e.score for e in ests]),
                vsd=vsd,
                gt_ids=[g[0] for g in gts],
                gt_visib=[float(g[2].visib_fract) for g in gts],
                est_poses=[(np.asarray(e.R, float), np.asarray(e.t, float)) for e in ests],
                **tables,
            )
        )
    return out


def check_gt_models(bop_split, targets: Sequence[TestTarget], dataset: BopDataset) -> None:
    """Every GT object in a target image needs a model (VSD and the matching would silently leave it out):
    ValueError naming the scene_gt.json file, the image and the object."""
    from hccepose.bop.models_dir import find_model_files

    model_ids = set(find_model_files(models_folder(dataset)))
    for scene_id, im_id in sorted({(t.scene_id, t.im_id) for t in targets}):
        scene = bop_split.scene(scene_id)
        for gt_id, gt in enumerate(scene.gt(im_id)):
            if gt.obj_id not in model_ids:
                raise ValueError(f"{scene.path / 'scene_gt.json'}: image {im_id}, instance {gt_id}: object "
                                 f"{gt.obj_id} has no model in {models_folder(dataset)} (models: "
                                 f"{sorted(model_ids)})")


def pose_scores(targets: Sequence[matching.TargetErrors], with_vsd: bool = True) -> dict:
    """bop19 / add_s / adi score blocks, overall and per object; ``curves``; ``by_visibility`` (overall, by the
    GT instances' visib_fract: :func:`visibility.scores_by_visibility`)."""

    def block(group: Sequence[matching.TargetErrors]) -> dict:
        return {
            "bop19": matching.bop19_scores(group, with_vsd=with_vsd),
            "add_s": matching.add_scores(group, "add"),
            "adi": matching.add_scores(group, "adi"),
            "targets": int(sum(t.inst_count for t in group)),
        }

    scores = block(targets)
    scores["curves"] = matching.recall_curves(targets, with_vsd=with_vsd)
    scores["by_visibility"] = scores_by_visibility(targets, with_vsd=with_vsd)
    scores["per_object"] = {str(obj): block(group) for obj, group in matching.group_by_object(targets).items()}
    return scores


def per_estimate_records(targets: Sequence[matching.TargetErrors]) -> list[dict]:
    """One record per kept estimate: ids, score, rank, its pose (``R`` row-major, ``t`` mm) and the GT instance
    the evaluator matched it to (``gt_id``: greedy matching on MSSD by decreasing score, each estimate to its
    lowest-error unmatched GT instance, :func:`matching.assignment`; ``matched`` false and ``gt_id`` None when no
    instance was left, the errors then against the closest one), its errors against that instance and the
    instance's visib_fract (for the report's samples)."""
    records = []
    for t in targets:
        cols = matching.assignment(t.mssd, t.mssd.shape[1])
        for i, score in enumerate(t.scores):
            if t.mssd.shape[1] == 0:
                continue
            matched = bool(cols[i] >= 0)
            j = int(cols[i]) if matched else int(np.argmin(t.mssd[i]))
            pose = t.est_poses[i] if i < len(t.est_poses) else None
            records.append({
                "scene_id": t.scene_id, "im_id": t.im_id, "obj_id": t.obj_id, "rank": i, "score": float(score),
                "gt_id": int(t.gt_ids[j]) if matched else None, "matched": matched,
                "mssd_mm": float(t.mssd[i, j]), "mspd_px": float(t.mspd[i, j]),
                "add_s_mm": float(t.add[i, j]), "adi_mm": float(t.adi[i, j]), "diameter": t.diameter,
                "vsd_mean": float(t.vsd[i, j].mean()) if t.vsd is not None else None,
                "visib_fract": float(t.gt_visib[j]) if j < len(t.gt_visib) else None,
                "R": pose[0].reshape(-1).tolist() if pose is not None else None,
                "t": pose[1].reshape(-1).tolist() if pose is not None else None,
            })
    return records
