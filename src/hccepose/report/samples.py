"""The report's best and worst estimates: picked by MSSD / diameter from scores_estimates.jsonl, joined to
their estimates.jsonl lines, each shown with its overlays (estimate green, GT red), its code-map comparison
figure (predicted beside GT codes, :mod:`.codemaps`) and its compact code-map strip."""

from __future__ import annotations

import logging
import math
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

from hccepose.bop import BopDataset
from hccepose.bop.models_dir import find_model_files
from hccepose.core.geometry import CropBox, crop_affine, crop_camera, project
from hccepose.mesh import compute_model_info, load_mesh
from hccepose.report import codemaps, viz
from hccepose.report.html import esc, fmt, img, note, per_object_value
from hccepose.report.inputs import ReportInputs, ids

log = logging.getLogger(__name__)

ZOOM_SIZE = 256
THUMB_WIDTH = 480
EST_COLOUR = (0, 200, 0)
GT_COLOUR = (230, 0, 0)


def relative_error(record: dict) -> float:
    """MSSD / diameter of a scores_estimates record (inf when missing)."""
    try:
        value = float(record["mssd_mm"]) / float(record["diameter"])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return math.inf
    return value if math.isfinite(value) else math.inf


def select_samples(errors: list[dict], n: int) -> list[tuple[str, dict]]:
    """The ceil(n/2) best and floor(n/2) worst estimates by MSSD / diameter (disjoint; all when fewer)."""
    order = sorted(errors, key=relative_error)
    n_best = min(len(order), (n + 1) // 2)
    n_worst = min(len(order) - n_best, n // 2)
    best = [("best", r) for r in order[:n_best]]
    worst = [("worst", r) for r in order[len(order) - n_worst:]][::-1] if n_worst else []
    return best + worst


def _score(record: dict) -> float:
    try:
        return float(record.get("score"))
    except (TypeError, ValueError):
        return math.nan


def _pose_distance(record: dict, line: dict) -> float:
    """max |t_a - t_b| (mm) + max |R_a - R_b| of two records' poses (inf when one has none)."""
    try:
        dt = np.abs(np.asarray(record["t"], float).reshape(3) - np.asarray(line["t"], float).reshape(3)).max()
        dr = np.abs(np.asarray(record["R"], float).reshape(9) - np.asarray(line["R"], float).reshape(9)).max()
    except (KeyError, TypeError, ValueError):
        return math.inf
    value = float(dt + dr)
    return value if math.isfinite(value) else math.inf


def join_estimate(record: dict, groups: dict[tuple[int, int, int], list[dict]]) -> dict | None:
    """The estimates.jsonl line of a scores_estimates record: the line of its image and object whose pose is the
    record's (the closest one: the results CSV rounds it), low-confidence lines included; for a record without a
    pose (an older eval), the rank-th best-scored line, or the one of closest score when those differ."""
    group = groups.get(ids(record))
    if not group:
        return None
    if record.get("t") is not None and record.get("R") is not None:
        best = min(group, key=lambda e: _pose_distance(record, e))
        return best if math.isfinite(_pose_distance(record, best)) else None
    rank = record.get("rank", 0)
    rank = int(rank) if isinstance(rank, (int, float)) and math.isfinite(rank) else 0
    score = _score(record)
    candidate = group[rank] if 0 <= rank < len(group) else None
    if candidate is not None and (not math.isfinite(score) or abs(_score(candidate) - score) <= 1e-4):
        return candidate
    if not math.isfinite(score):
        return candidate
    return min(group, key=lambda e: abs(_score(e) - score))


def group_estimates(estimates: list[dict]) -> dict[tuple[int, int, int], list[dict]]:
    """Estimates with a pose (successful or low-confidence: both are in the results CSV) by (scene_id, im_id,
    obj_id), best score first; lines without ids, score or pose are skipped."""
    groups: dict[tuple[int, int, int], list[dict]] = defaultdict(list)
    for e in estimates:
        key = ids(e)
        if key is not None and math.isfinite(_score(e)) and e.get("R") is not None and e.get("t") is not None \
                and (e.get("success", True) or e.get("low_confidence")):
            groups[key].append(e)
    for g in groups.values():
        g.sort(key=lambda e: -_score(e))
    return groups


def sample_poses(record: dict, est: dict | None, models: Models
                 ) -> tuple[tuple[np.ndarray, np.ndarray] | None, tuple[np.ndarray, np.ndarray] | None]:
    """(estimate pose, GT pose) a sample draws: the pose eval scored (the record's, else its estimates.jsonl
    line's) and the GT instance eval matched it to (None where either is unknown)."""
    source = record if record.get("R") is not None and record.get("t") is not None else est
    pose = None
    if source is not None and source.get("R") is not None and source.get("t") is not None:
        pose = (np.asarray(source["R"], dtype=np.float64).reshape(3, 3),
                np.asarray(source["t"], dtype=np.float64).reshape(3))
    return pose, models.gt_pose(record)


class Models:
    """Meshes, infos and GT poses of a dataset split, loaded on first use."""

    def __init__(self, root: Path, split: str):
        self.dataset = BopDataset(root)
        self.split = split
        self._meshes: dict[int, object] = {}
        self._infos: dict | None = None

    def mesh(self, obj_id: int):
        if obj_id not in self._meshes:
            files = find_model_files(self.dataset.models_dir) if self.dataset.models_dir.is_dir() else {}
            if obj_id not in files:
                raise FileNotFoundError(f"{self.dataset.models_dir}: no model file for object {obj_id}")
            self._meshes[obj_id] = load_mesh(files[obj_id])
        return self._meshes[obj_id]

    def info(self, obj_id: int):
        if self._infos is None:
            path = self.dataset.models_dir / "models_info.json"
            self._infos = dict(self.dataset.models_info) if path.is_file() else {}
        if obj_id not in self._infos:
            self._infos[obj_id] = compute_model_info(self.mesh(obj_id))
        return self._infos[obj_id]

    def gt_pose(self, record: dict) -> tuple[np.ndarray, np.ndarray] | None:
        """(R, t) of the GT instance a scores_estimates record was scored against, or None."""
        scene = self.dataset.split(self.split).scene(int(record["scene_id"]))
        gt_id = record.get("gt_id")
        if not scene.has_gt or gt_id is None:
            return None
        gts, gt_id = scene.gt(int(record["im_id"])), int(gt_id)
        return (gts[gt_id].R, gts[gt_id].t) if 0 <= gt_id < len(gts) else None


def _zoom_crop(K, poses, corners, width: int, height: int):
    """A square crop around the projected boxes of the given poses (clipped to the image), or None."""
    pts = []
    for R, t in poses:
        if np.all((corners @ R.T + t)[:, 2] > 1.0):
            pts.append(project(K, R, t, corners))
    if not pts:
        return None
    uv = np.clip(np.concatenate(pts), [-0.5, -0.5], [width - 0.5, height - 0.5])
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    side = max(32.0, 1.25 * float(np.max(hi - lo)))
    return CropBox(float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2), side)


def _rel(path: Path) -> str:
    """A sample file's path relative to the page (samples/NAME)."""
    return path.relative_to(path.parent.parent).as_posix()


def _overlays(inputs: ReportInputs, record: dict, est: dict, models: Models, stem: Path) -> str:
    """Write the full-image and zoomed overlays of an estimate; returns their HTML."""
    obj_id, scene_id, im_id = int(record["obj_id"]), int(record["scene_id"]), int(record["im_id"])
    scene = models.dataset.split(inputs.split).scene(scene_id)
    image = scene.read_rgb(im_id)
    K = scene.camera(im_id).K
    mesh, info = models.mesh(obj_id), models.info(obj_id)
    pose, gt_pose = sample_poses(record, est, models)
    if pose is None:
        return note("no pose for this estimate: overlay left out")
    R, t = pose
    overlay = viz.draw_pose_overlay(image, K, mesh, R, t, color=EST_COLOUR, gt_pose=gt_pose, gt_color=GT_COLOUR,
                                    info=info)
    height, width = image.shape[:2]
    scale = min(1.0, THUMB_WIDTH / width)
    thumb = overlay if scale == 1.0 else cv2.resize(overlay, (round(width * scale), round(height * scale)),
                                                    interpolation=cv2.INTER_AREA)
    parts = [img(_rel(viz.save_png(stem.with_name(stem.name + "_full.png"), thumb)), "overlay")]
    poses = [(R, t)] + ([gt_pose] if gt_pose is not None else [])
    crop = _zoom_crop(K, poses, viz.box_corners(info), width, height)
    if crop is not None:
        # drawn again at zoom resolution (with the crop's camera) so that the lines stay sharp
        A = crop_affine(crop, ZOOM_SIZE)
        zoom_image = cv2.warpAffine(image, A[:2], (ZOOM_SIZE, ZOOM_SIZE), flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        zoom = viz.draw_pose_overlay(zoom_image, crop_camera(K, crop, ZOOM_SIZE), mesh, R, t, color=EST_COLOUR,
                                     gt_pose=gt_pose, gt_color=GT_COLOUR, info=info)
        parts.append(img(_rel(viz.save_png(stem.with_name(stem.name + "_zoom.png"), zoom)), "overlay (zoom)"))
    notes = "" if gt_pose is not None else note(
        "no GT pose for this estimate: estimate only" if record.get("matched", True) else
        "no GT instance was left to match this estimate to (more estimates than instances): estimate only")
    return " ".join(parts) + notes


def _model_info(models: Models | None, obj_id: int, surfaces: codemaps.Surfaces) -> tuple[object, str]:
    """The models_info box of the object, else the maps' own extent (with a caption saying so)."""
    if models is not None:
        try:
            return models.info(obj_id), ""
        except (OSError, ValueError, KeyError) as exc:
            log.warning("object %d: no model info (%s)", obj_id, exc)
    return codemaps.box_from_maps(surfaces), "; xyz colours normalised by the maps' own extent (no models_info)"


def _gt_for(models: Models | None, record: dict, saved: codemaps.SavedMaps, info, scheme: str,
            levels: int) -> tuple[codemaps.Surfaces | None, str]:
    """The GT surfaces of the estimate's crop, or None with the reason."""
    if models is None:
        return None, "no dataset: GT codes left out"
    if saved.crop is None or saved.K is None:
        return None, "the maps file has no crop/K: GT codes left out"
    try:
        pose = models.gt_pose(record)
        if pose is None:
            return None, "no GT pose for this estimate: GT codes left out"
        size = saved.surfaces.mask.shape[0]
        return codemaps.gt_surfaces(models.mesh(int(record["obj_id"])), info, saved.K, saved.crop, pose, size,
                                    scheme, levels), ""
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return None, f"GT codes left out ({exc})"


def _code_maps(inputs: ReportInputs, record: dict, est: dict, models: Models | None, stem: Path) -> str:
    """Write the comparison figure and the strip of an estimate; returns their HTML (or a note)."""
    try:
        saved = codemaps.read_maps(inputs.pred_dir, est.get("coords_file"))
    except codemaps.MapsUnavailable as exc:
        return note(str(exc))
    obj_id = int(record["obj_id"])
    run = inputs.run or {}
    scheme = str(per_object_value(run, "scheme", obj_id, "hcce"))
    levels = int(per_object_value(run, "levels", obj_id, 8))
    info, info_caption = _model_info(models, obj_id, saved.surfaces)
    pred = saved.surfaces
    pred.codes, codes_caption = codemaps.predicted_codes(pred, info, scheme, levels)
    gt, gt_caption = _gt_for(models, record, saved, info, scheme, levels)
    figure = codemaps.plot_code_comparison(pred, gt, info, scheme, levels, stem.with_name(stem.name + "_codes.png"))
    strip = viz.code_map_strip(pred.mask, pred.front, pred.back, info, codes=pred.codes, scheme=scheme,
                               levels=levels)
    strip_path = viz.save_png(stem.with_name(stem.name + "_strip.png"), strip)
    caption = f"{scheme}, {levels} levels; {codes_caption}{info_caption}"
    caption += "; GT codes rendered from the mesh at the GT pose for the same crop" if gt is not None else \
        f"; {gt_caption}"
    return (f'{img(_rel(figure), "predicted and GT code maps")}<br><span class="note">{esc(caption)}; '
            f'|Δ|: mean absolute code difference inside both masks. </span>'
            f'<a href="{esc(_rel(strip_path))}">compact strip</a>')


def _sample_caption(kind: str, index: int, record: dict, est: dict | None) -> str:
    rel = relative_error(record)
    fields = [
        ("scene", record.get("scene_id")), ("image", record.get("im_id")), ("object", record.get("obj_id")),
        ("score", fmt(record.get("score"))), ("MSSD (mm)", fmt(record.get("mssd_mm"), 1)),
        ("MSSD / diameter", fmt(rel if math.isfinite(rel) else None)),
        ("MSPD (px)", fmt(record.get("mspd_px"), 1)), ("ADD(-S) (mm)", fmt(record.get("add_s_mm"), 1)),
        ("VSD mean", fmt(record.get("vsd_mean"))), ("GT visib", fmt(record.get("visib_fract"), 2)),
    ]
    if est is not None:
        fields += [("inliers", fmt(est.get("inliers"))), ("confidence", fmt(est.get("confidence"))),
                   ("box source", est.get("source", "–"))]
    if record.get("gt_id") is not None:
        fields.append(("GT instance", record.get("gt_id")))
    text = ", ".join(f"{k} {v}" for k, v in fields)
    label = " (low confidence: below min_confidence, kept in the results with its low score)" \
        if est is not None and est.get("low_confidence") else ""
    return f"<p><b>{esc(kind)} #{index + 1}</b>{esc(label)}: {esc(text)}</p>"


def _sample_block(inputs: ReportInputs, kind: str, index: int, record: dict, groups: dict, models: Models | None,
                  out_dir: Path) -> str:
    est = join_estimate(record, groups) if groups else None
    block = ['<div class="sample">', _sample_caption(kind, index, record, est)]
    stem = out_dir / "samples" / f"{kind}_{index:02d}"
    if inputs.estimates is not None and est is None:
        block.append(note("no matching line in estimates.jsonl"))
    if est is not None:
        if models is not None:
            try:
                block.append(_overlays(inputs, record, est, models, stem))
            except (OSError, ValueError, KeyError) as exc:
                block.append(note(f"overlay left out: {exc}"))
        try:
            block.append("<br>" + _code_maps(inputs, record, est, models, stem))
        except (OSError, ValueError, KeyError) as exc:
            block.append(note(f"code maps left out: {exc}"))
    block.append("</div>")
    return "\n".join(block)


def section_samples(inputs: ReportInputs, out_dir: Path, samples: int) -> str:
    """The best and worst ``samples`` estimates, each in a block of pictures."""
    out = ["<h2>Best and worst estimates</h2>"]
    if samples <= 0:
        out.append(note("samples disabled (the number of samples is 0)."))
        return "\n".join(out)
    if not inputs.errors:
        out.append(note("no per-estimate errors (scores_estimates.jsonl missing or empty): no samples."))
        return "\n".join(out)
    out.append(note("ranked by MSSD / diameter; estimated pose in green, ground truth in red: the GT instance eval "
                    "matched the estimate to."))
    groups = group_estimates(inputs.estimates) if inputs.estimates is not None else {}
    if inputs.estimates is None:
        out.append(note("no estimates.jsonl in the prediction folder: overlays and code maps left out."))
    models = None
    if inputs.dataset is not None and inputs.split:
        models = Models(inputs.dataset, inputs.split)
    elif inputs.estimates is not None:
        out.append(note("no dataset/split (name the dataset and the split, or keep run.json beside the predictions): "
                         "overlays left out."))
    counters: dict[str, int] = defaultdict(int)
    for kind, record in select_samples(inputs.errors, samples):
        out.append(_sample_block(inputs, kind, counters[kind], record, groups, models, out_dir))
        counters[kind] += 1
    return "\n".join(out)
