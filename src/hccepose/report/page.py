"""``hccepose report``: one self-contained HTML page (index.html, PNGs beside it, no scripts or external assets)
for a prediction folder and its scores.

It reads exactly what ``hccepose predict`` and ``hccepose eval`` write (docs/INTERFACES.md): ``scores.json``
and ``scores_estimates.jsonl`` (required: the scores), and, each optional, ``run.json``, ``timings.json``,
``estimates.jsonl``, ``coords/*.npz`` and the BOP dataset (images, models, GT). Sections: run metadata (with a
warning when the boxes are the GT oracle), scores overall and per object, recall-vs-threshold curves, the best
and worst estimates by MSSD / diameter with their overlays (estimate green, GT red) and code-map strips, and
the timings per stage. A missing optional input leaves its section out with a note.
"""

from __future__ import annotations

import datetime
import html
import json
import logging
import math
import zipfile
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from hccepose.bop import BopDataset, ModelInfo
from hccepose.bop.models_dir import find_model_files
from hccepose.core.geometry import CropBox, crop_affine, crop_camera, project
from hccepose.core.io import OWNED_MARKER, atomic_write, atomic_write_text, check_complete, mark_owned
from hccepose.evaluate.api import estimates_path
from hccepose.mesh import compute_model_info, load_mesh
from hccepose.report import viz

log = logging.getLogger(__name__)

ORACLE_SOURCE = "gt-oracle"
ZOOM_SIZE = 256
THUMB_WIDTH = 480
EST_COLOUR = (0, 200, 0)
GT_COLOUR = (230, 0, 0)

# (column header, path into a score block)
POSE_COLUMNS = (
    ("AR", ("bop19", "AR")), ("AR_VSD", ("bop19", "AR_VSD")), ("AR_MSSD", ("bop19", "AR_MSSD")),
    ("AR_MSPD", ("bop19", "AR_MSPD")), ("ADD(-S) 0.1d", ("add_s", "recall_0.1d")), ("ADD(-S) AUC", ("add_s", "auc")),
    ("ADD-S 0.1d", ("adi", "recall_0.1d")), ("ADD-S AUC", ("adi", "auc")), ("segm AP", ("segm", "AP")),
    ("targets", ("targets",)),
)
COORD_COLUMNS = tuple((f"{s} {p}%", ("coords", f"{s}_{p}")) for s in ("front", "back") for p in (2, 5, 10))
CURVES = (
    ("vsd", "VSD", "correctness threshold θ"), ("mssd", "MSSD", "threshold (× diameter)"),
    ("mspd", "MSPD", "threshold (px at 640 px width)"), ("add_s_mm", "ADD(-S)", "threshold (mm)"),
)
STAGE_ORDER = ("crop", "network", "decode", "pnp", "image")

#: the command name in the marker of a report folder (core.io.OWNED_MARKER)
MADE_BY = "hccepose report"

CSS = """
body { font-family: sans-serif; margin: 1.5em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: right; }
th { background: #f0f0f0; } td.key, th.key { text-align: left; }
.note { color: #555; font-style: italic; }
.warn { background: #fff3cd; border: 1px solid #e0b000; padding: 0.6em; }
.sample { border: 1px solid #ddd; padding: 0.5em; margin: 0.6em 0; }
.sample img { margin: 2px; vertical-align: top; max-width: 100%; }
.big { font-size: 1.3em; font-weight: bold; }
"""


# ------------------------------------------------------------------------------------------------ inputs


def _read_json(path: Path, what: str) -> dict:
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise FileNotFoundError(f"{path}: cannot read the {what} ({exc})") from exc
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: the {what} is not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path}: the {what} must be a JSON object, got {type(data).__name__}")
    return data


def _read_jsonl(path: Path) -> list[dict]:
    records = []
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: line {n} is not valid JSON ({exc})") from exc
        if not isinstance(record, dict):
            raise ValueError(f"{path}: line {n} must be a JSON object")
        records.append(record)
    return records


def inside(folder: Path, relative: object) -> Path | None:
    """``folder / relative`` when ``relative`` is a relative path that stays inside ``folder`` (no ``..``
    out of it, not absolute, no link leading out), else None: paths read from a file never escape it."""
    if not isinstance(relative, str) or not relative or "\0" in relative:
        return None
    rel = Path(relative)
    if rel.is_absolute() or ".." in rel.parts:
        return None
    path = folder / rel
    try:
        path.resolve().relative_to(folder.resolve())
    except (ValueError, OSError):
        return None
    return path


def resolve_scores_path(pred_dir: Path, scores_path: str | Path | None) -> Path:
    """The scores file: the one given, else PRED_DIR/scores.json, else PRED_DIR/../scores.json."""
    if scores_path is not None:
        path = Path(scores_path)
        if not path.is_file():
            raise FileNotFoundError(f"scores file not found: {path}")
        return path
    candidates = [pred_dir / "scores.json", pred_dir.parent / "scores.json"]
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(
        f"no scores file: looked for {candidates[0]} and {candidates[1]}; run `hccepose eval --out FILE` on the "
        f"predictions first, or pass --scores FILE"
    )


@dataclass
class ReportInputs:
    """Everything the page is made of; optional parts are None (or empty) when their file is missing."""

    pred_dir: Path
    scores_path: Path
    scores: dict
    errors: list[dict] = field(default_factory=list)  # scores_estimates.jsonl
    estimates: list[dict] | None = None  # estimates.jsonl
    run: dict | None = None
    timings: dict | None = None
    dataset: Path | None = None
    split: str | None = None
    notes: list[str] = field(default_factory=list)


def load_inputs(pred_dir: str | Path, scores_path: str | Path | None = None, dataset: str | Path | None = None,
                split: str | None = None) -> ReportInputs:
    pred_dir = Path(pred_dir)
    if not pred_dir.is_dir():
        raise FileNotFoundError(f"prediction folder not found: {pred_dir}")
    check_complete(pred_dir, "report")
    path = resolve_scores_path(pred_dir, scores_path)
    inputs = ReportInputs(pred_dir, path, _read_json(path, "scores file"))
    errors_path = estimates_path(path)
    if errors_path.is_file():
        records = _read_jsonl(errors_path)
        inputs.errors = [r for r in records if _ids(r) is not None]
        if len(inputs.errors) < len(records):
            inputs.notes.append(f"{errors_path.name}: {len(records) - len(inputs.errors)} line(s) without "
                                f"scene_id/im_id/obj_id ignored")
    else:
        inputs.notes.append(f"no per-estimate errors ({errors_path.name}): best/worst samples left out")
    if (pred_dir / "estimates.jsonl").is_file():
        inputs.estimates = _read_jsonl(pred_dir / "estimates.jsonl")
    if (pred_dir / "run.json").is_file():
        inputs.run = _read_json(pred_dir / "run.json", "run metadata")
    if (pred_dir / "timings.json").is_file():
        inputs.timings = _read_json(pred_dir / "timings.json", "timings file")
    run = inputs.run or {}
    root = dataset if dataset is not None else run.get("dataset")
    inputs.split = split if split is not None else run.get("split")
    if root is not None:
        root = Path(root)
        if root.is_dir():
            inputs.dataset = root
        else:
            inputs.notes.append(f"dataset folder {root} not found: overlays left out")
    return inputs


# ------------------------------------------------------------------------------------------------ helpers


def _esc(value: object) -> str:
    return html.escape(str(value), quote=True)


def _get(block: dict | None, path: tuple[str, ...]):
    value = block
    for key in path:
        if not isinstance(value, dict) or key not in value:
            return None
        value = value[key]
    return value


def _fmt(value: object, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "–" if not math.isfinite(value) else f"{value:.{digits}f}"
    return str(value)


def _table(header: list[str], rows: list[list[str]], key_columns: int = 1) -> str:
    """An HTML table; cells are escaped here."""
    def row(cells: list[str], tag: str) -> str:
        return "<tr>" + "".join(
            f'<{tag}{" class=key" if i < key_columns else ""}>{_esc(c)}</{tag}>' for i, c in enumerate(cells)
        ) + "</tr>"

    return "<table>" + row(header, "th") + "".join(row(r, "td") for r in rows) + "</table>"


def _note(text: str) -> str:
    return f'<p class="note">{_esc(text)}</p>'


def _img(rel: str, alt: str) -> str:
    return f'<img src="{_esc(rel)}" alt="{_esc(alt)}">'


def _per_object_value(run: dict, key: str, obj_id: int, default):
    """run.json's scheme/levels: one value, or a dict by object id (JSON keys are strings)."""
    value = run.get(key, default)
    if isinstance(value, dict):
        value = value.get(str(obj_id), value.get(obj_id, default))
    return default if value is None else value


def is_oracle(inputs: ReportInputs) -> bool:
    """True when the boxes came from the GT (run.json's detections, or any estimate's source)."""
    det = (inputs.run or {}).get("detections")
    names = [det] if isinstance(det, str) else list(det.values()) if isinstance(det, dict) else []
    if any(isinstance(n, str) and ORACLE_SOURCE in n for n in names):
        return True
    return any(e.get("source") == ORACLE_SOURCE for e in inputs.estimates or [])


# ------------------------------------------------------------------------------------------------ sections


def section_run(inputs: ReportInputs) -> str:
    out = ["<h2>Run</h2>"]
    if is_oracle(inputs):
        out.append('<p class="warn"><b>GT-oracle boxes.</b> The 2D boxes given to the pose estimator are the '
                   "ground-truth visible boxes (scene_gt_info bbox_visib), not detections: these scores measure "
                   "pose estimation given perfect detection, not a full detection + pose pipeline.</p>")
    if inputs.run is None:
        out.append(_note("no run.json in the prediction folder: run metadata left out"))
    else:
        rows = [[k, v if isinstance(v, str) else json.dumps(v)] for k, v in inputs.run.items()]
        out.append(_table(["field", "value"], rows, key_columns=2))
    meta = inputs.scores.get("meta")
    if isinstance(meta, dict):
        out.append("<p>Evaluation:</p>")
        rows = [[k, v if isinstance(v, str) else json.dumps(v)] for k, v in meta.items()]
        out.append(_table(["field", "value"], rows, key_columns=2))
    out.append(f"<p>Scores file: {_esc(inputs.scores_path)}</p>")
    return "\n".join(out)


def _score_rows(scores: dict, columns) -> list[list[str]]:
    rows = [["all"] + [_fmt(_get(scores, p)) for _, p in columns]]
    per_object = scores.get("per_object") or {}
    for obj in sorted(per_object, key=lambda k: (len(str(k)), str(k))):
        rows.append([f"obj {obj}"] + [_fmt(_get(per_object[obj], p)) for _, p in columns])
    return rows


def _present(scores: dict, path: tuple[str, ...]) -> bool:
    blocks = [scores, *(scores.get("per_object") or {}).values()]
    return any(_get(b, path) is not None for b in blocks)


def section_scores(scores: dict) -> str:
    out = ["<h2>Scores</h2>"]
    ar = _get(scores, ("bop19", "AR"))
    out.append(f'<p class="big">BOP19 AR = {_esc(_fmt(ar))}</p>')
    columns = [c for c in POSE_COLUMNS if _present(scores, c[1])]
    out.append(_table(["object"] + [c[0] for c in columns], _score_rows(scores, columns)))
    out.append(_note("ADD(-S): ADD for asymmetric, ADD-S for symmetric objects; recall at 0.1 × diameter and AUC "
                     "over 0..100 mm. ADD-S: ADD-S for every object."))
    if not _present(scores, ("bop19", "AR_VSD")):
        out.append(_note("VSD was not computed (no depth): AR is the mean of AR_MSSD and AR_MSPD."))
    if not _present(scores, ("segm", "AP")):
        out.append(_note("no segmentation AP (eval ran without --segmentation)."))
    if _present(scores, ("coords",)):
        out.append("<p>Coordinate accuracy: share of predicted coordinates within p % of the diameter.</p>")
        out.append(_table(["object"] + [c[0] for c in COORD_COLUMNS], _score_rows(scores, COORD_COLUMNS)))
    else:
        out.append(_note("no coordinate accuracy (eval ran without --coords)."))
    return "\n".join(out)


def plot_curves(curves: dict, path: Path) -> Path | None:
    """A 2x2 figure of recall vs threshold (one panel per curve present); None when there is none."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    present = [c for c in CURVES if isinstance(curves.get(c[0]), dict)]
    if not present:
        return None
    fig = Figure(figsize=(9, 7), dpi=90)
    FigureCanvasAgg(fig)
    for i, (key, title, xlabel) in enumerate(present):
        ax = fig.add_subplot(2, 2, i + 1)
        x = np.array(curves[key].get("thresholds", []), dtype=float)
        y = np.array([np.nan if v is None else v for v in curves[key].get("recall", [])], dtype=float)
        if len(x) == len(y) and len(x):
            ax.plot(x, y, marker="o" if len(x) <= 20 else None, markersize=3)
        ax.set_title(title)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("recall")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"))
    return path


def section_curves(scores: dict, out_dir: Path) -> str:
    out = ["<h2>Recall vs threshold</h2>"]
    curves = scores.get("curves")
    path = plot_curves(curves, out_dir / "curves.png") if isinstance(curves, dict) else None
    if path is None:
        out.append(_note("the scores file has no recall curves."))
    else:
        out.append(_img(path.name, "recall vs threshold curves"))
    return "\n".join(out)


def section_timings(timings: dict | None) -> str:
    out = ["<h2>Timings</h2>"]
    if timings is None:
        out.append(_note("no timings.json in the prediction folder."))
        return "\n".join(out)
    stages = [k for k, v in timings.items() if isinstance(v, dict)]
    stages.sort(key=lambda s: (STAGE_ORDER.index(s) if s in STAGE_ORDER else len(STAGE_ORDER), s))
    rows = [[s, _fmt(timings[s].get("median_ms"), 2), _fmt(timings[s].get("mean_ms"), 2)] for s in stages]
    out.append(_table(["stage", "median (ms)", "mean (ms)"], rows))
    counts = [[k, _fmt(v)] for k, v in timings.items() if not isinstance(v, dict)]
    if counts:
        out.append(_table(["count", "value"], counts))
    out.append(_note("crop/network/decode/pnp: per estimate (the network time of a batch shared by its "
                     "detections); image: wall time per image, reading included."))
    return "\n".join(out)


# ------------------------------------------------------------------------------------------------ samples


def _relative_error(record: dict) -> float:
    try:
        value = float(record["mssd_mm"]) / float(record["diameter"])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return math.inf
    return value if math.isfinite(value) else math.inf


def select_samples(errors: list[dict], n: int) -> list[tuple[str, dict]]:
    """The ceil(n/2) best and floor(n/2) worst estimates by MSSD / diameter (disjoint; all when fewer)."""
    order = sorted(errors, key=_relative_error)
    n_best = min(len(order), (n + 1) // 2)
    n_worst = min(len(order) - n_best, n // 2)
    best = [("best", r) for r in order[:n_best]]
    worst = [("worst", r) for r in order[len(order) - n_worst:]][::-1] if n_worst else []
    return best + worst


def join_estimate(record: dict, groups: dict[tuple[int, int, int], list[dict]]) -> dict | None:
    """The estimates.jsonl line of a scores_estimates record: the rank-th best-scored successful estimate of
    its image and object (the order eval ranks them in), or the one of closest score when those differ."""
    group = groups.get(_ids(record))
    if not group:
        return None
    rank = record.get("rank", 0)
    rank = int(rank) if isinstance(rank, (int, float)) and math.isfinite(rank) else 0
    score = _score(record)
    candidate = group[rank] if 0 <= rank < len(group) else None
    if candidate is not None and (not math.isfinite(score) or abs(_score(candidate) - score) <= 1e-4):
        return candidate
    if not math.isfinite(score):
        return candidate
    return min(group, key=lambda e: abs(_score(e) - score))


def _ids(record: dict) -> tuple[int, int, int] | None:
    """(scene_id, im_id, obj_id) of a record, or None when they are missing or not integers."""
    try:
        return int(record["scene_id"]), int(record["im_id"]), int(record["obj_id"])
    except (KeyError, TypeError, ValueError):
        return None


def _score(record: dict) -> float:
    try:
        return float(record.get("score"))
    except (TypeError, ValueError):
        return math.nan


def group_estimates(estimates: list[dict]) -> dict[tuple[int, int, int], list[dict]]:
    """Successful estimates (with a pose) by (scene_id, im_id, obj_id), best score first; lines without ids
    or score are skipped."""
    groups: dict[tuple[int, int, int], list[dict]] = defaultdict(list)
    for e in estimates:
        key = _ids(e)
        if key is not None and math.isfinite(_score(e)) and e.get("success", True) and e.get("R") is not None \
                and e.get("t") is not None:
            groups[key].append(e)
    for g in groups.values():
        g.sort(key=lambda e: -_score(e))
    return groups


class _Models:
    """Meshes and infos of a dataset, loaded on first use."""

    def __init__(self, root: Path):
        self.dataset = BopDataset(root)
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


def _box_from_maps(mask: np.ndarray, front: np.ndarray, back: np.ndarray):
    pts = np.concatenate([front[mask], back[mask]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    size = np.maximum(hi - lo, 1e-6)
    return ModelInfo(diameter=float(np.linalg.norm(size)), min_xyz=lo, size_xyz=size)


def _strip(inputs: ReportInputs, est: dict, obj_id: int, models: _Models | None, path: Path) -> str:
    """Write the code-map strip of an estimate; returns HTML (an image and a caption, or a note)."""
    coords_file = est.get("coords_file")
    if not coords_file:
        return _note("no coordinate maps saved for this estimate (predict --no-coords): no code-map strip")
    npz = inside(inputs.pred_dir, coords_file)
    if npz is None:
        return _note(f"coordinate maps path {str(coords_file)!r} is not a file inside the prediction folder: "
                     f"not read, no code-map strip")
    try:
        with np.load(npz) as data:
            mask = data["mask"].astype(bool)
            front, back = data["front_xyz"].astype(np.float64), data["back_xyz"].astype(np.float64)
            codes = data["codes"].astype(np.float32) if "codes" in data else None
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        return _note(f"coordinate maps {coords_file} unreadable ({exc}): no code-map strip")
    if not mask.any():
        return _note("empty predicted mask: no code-map strip")
    run = inputs.run or {}
    scheme = str(_per_object_value(run, "scheme", obj_id, "hcce"))
    levels = int(_per_object_value(run, "levels", obj_id, 8))
    caption = f"{scheme}, {levels} levels; codes as predicted (sigmoid)"
    info = None
    if models is not None:
        try:
            info = models.info(obj_id)
        except (OSError, ValueError, KeyError) as exc:
            log.warning("object %d: no model info (%s)", obj_id, exc)
    if info is None:
        info = _box_from_maps(mask, front, back)
        caption += "; xyz colours normalised by the maps' own extent (no models_info)"
    try:
        strip = viz.code_map_strip(mask, front, back, info, codes=codes, scheme=scheme, levels=levels)
    except ValueError as exc:
        if codes is None:
            return _note(f"code-map strip failed: {exc}")
        strip = viz.code_map_strip(mask, front, back, info, codes=None, scheme=scheme, levels=levels)
        caption = f"{scheme}, {levels} levels; saved codes unusable ({exc}), re-encoded from the decoded xyz"
    if codes is None:
        caption = f"{scheme}, {levels} levels; codes re-encoded from the decoded xyz (none saved)"
    viz.save_png(path, strip)
    image = _img(path.relative_to(path.parent.parent).as_posix(), "code-map strip")
    return f'{image}<br><span class="note">{_esc(caption)}</span>'


def _overlays(inputs: ReportInputs, record: dict, est: dict, models: _Models, stem: Path) -> str:
    """Write the full-image and zoomed overlays of an estimate; returns their HTML."""
    obj_id, scene_id, im_id = int(record["obj_id"]), int(record["scene_id"]), int(record["im_id"])
    scene = models.dataset.split(inputs.split).scene(scene_id)
    image = scene.read_rgb(im_id)
    K = scene.camera(im_id).K
    mesh, info = models.mesh(obj_id), models.info(obj_id)
    R = np.asarray(est["R"], dtype=np.float64).reshape(3, 3)
    t = np.asarray(est["t"], dtype=np.float64).reshape(3)
    gt_pose = None
    notes = []
    gt_id = record.get("gt_id")
    if scene.has_gt and gt_id is not None:
        gts = scene.gt(im_id)
        if 0 <= int(gt_id) < len(gts):
            gt_pose = (gts[int(gt_id)].R, gts[int(gt_id)].t)
    if gt_pose is None:
        notes.append("no GT pose for this estimate: estimate only")
    overlay = viz.draw_pose_overlay(image, K, mesh, R, t, color=EST_COLOUR, gt_pose=gt_pose, gt_color=GT_COLOUR,
                                    info=info)
    height, width = image.shape[:2]
    scale = min(1.0, THUMB_WIDTH / width)
    thumb = overlay if scale == 1.0 else cv2.resize(overlay, (round(width * scale), round(height * scale)),
                                                    interpolation=cv2.INTER_AREA)
    parts = []
    full = viz.save_png(stem.with_name(stem.name + "_full.png"), thumb)
    parts.append(_img(full.relative_to(full.parent.parent).as_posix(), "overlay"))
    poses = [(R, t)] + ([gt_pose] if gt_pose is not None else [])
    crop = _zoom_crop(K, poses, viz.box_corners(info), width, height)
    if crop is not None:
        # drawn again at zoom resolution (with the crop's camera) so that the lines stay sharp
        A = crop_affine(crop, ZOOM_SIZE)
        zoom_image = cv2.warpAffine(image, A[:2], (ZOOM_SIZE, ZOOM_SIZE), flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        zoom = viz.draw_pose_overlay(zoom_image, crop_camera(K, crop, ZOOM_SIZE), mesh, R, t, color=EST_COLOUR,
                                     gt_pose=gt_pose, gt_color=GT_COLOUR, info=info)
        path = viz.save_png(stem.with_name(stem.name + "_zoom.png"), zoom)
        parts.append(_img(path.relative_to(path.parent.parent).as_posix(), "overlay (zoom)"))
    return " ".join(parts) + "".join(_note(n) for n in notes)


def _sample_caption(kind: str, index: int, record: dict, est: dict | None) -> str:
    rel = _relative_error(record)
    fields = [
        ("scene", record.get("scene_id")), ("image", record.get("im_id")), ("object", record.get("obj_id")),
        ("score", _fmt(record.get("score"))), ("MSSD (mm)", _fmt(record.get("mssd_mm"), 1)),
        ("MSSD / diameter", _fmt(rel if math.isfinite(rel) else None)),
        ("MSPD (px)", _fmt(record.get("mspd_px"), 1)), ("ADD(-S) (mm)", _fmt(record.get("add_s_mm"), 1)),
        ("VSD mean", _fmt(record.get("vsd_mean"))),
    ]
    if est is not None:
        fields += [("inliers", _fmt(est.get("inliers"))), ("confidence", _fmt(est.get("confidence"))),
                   ("box source", est.get("source", "–"))]
    text = ", ".join(f"{k} {v}" for k, v in fields)
    return f"<p><b>{_esc(kind)} #{index + 1}</b>: {_esc(text)}</p>"


def section_samples(inputs: ReportInputs, out_dir: Path, samples: int) -> str:
    out = ["<h2>Best and worst estimates</h2>"]
    if samples <= 0:
        out.append(_note("samples disabled (--samples 0)."))
        return "\n".join(out)
    if not inputs.errors:
        out.append(_note("no per-estimate errors (scores_estimates.jsonl missing or empty): no samples."))
        return "\n".join(out)
    out.append(_note("ranked by MSSD / diameter; estimated pose in green, ground truth in red."))
    groups = group_estimates(inputs.estimates) if inputs.estimates is not None else {}
    if inputs.estimates is None:
        out.append(_note("no estimates.jsonl in the prediction folder: overlays and strips left out."))
    models = None
    if inputs.dataset is not None and inputs.split:
        models = _Models(inputs.dataset)
    elif inputs.estimates is not None:
        out.append(_note("no dataset/split (give --dataset and --split, or run.json): overlays left out."))
    counters: dict[str, int] = defaultdict(int)
    for kind, record in select_samples(inputs.errors, samples):
        index = counters[kind]
        counters[kind] += 1
        est = join_estimate(record, groups) if groups else None
        block = ['<div class="sample">', _sample_caption(kind, index, record, est)]
        stem = out_dir / "samples" / f"{kind}_{index:02d}"
        if inputs.estimates is not None and est is None:
            block.append(_note("no matching line in estimates.jsonl"))
        if est is not None:
            if models is not None:
                try:
                    block.append(_overlays(inputs, record, est, models, stem))
                except (OSError, ValueError, KeyError) as exc:
                    block.append(_note(f"overlay left out: {exc}"))
            try:
                block.append("<br>" + _strip(inputs, est, int(record["obj_id"]), models,
                                             stem.with_name(stem.name + "_strip.png")))
            except (OSError, ValueError, KeyError) as exc:
                block.append(_note(f"code-map strip left out: {exc}"))
        block.append("</div>")
        out.append("\n".join(block))
    return "\n".join(out)


# ------------------------------------------------------------------------------------------------ page


def write_report(pred_dir: str | Path, scores_path: str | Path | None = None, dataset: str | Path | None = None,
                 split: str | None = None, out_dir: str | Path | None = None, samples: int = 6) -> Path:
    """Write the HTML report of a prediction folder; returns the path of index.html (default folder:
    PRED_DIR/report). Raises FileNotFoundError when the folder or the scores file is missing."""
    inputs = load_inputs(pred_dir, scores_path, dataset, split)
    out = Path(out_dir) if out_dir is not None else inputs.pred_dir / "report"
    if (out / "index.html").is_file() and not (out / OWNED_MARKER).is_file():
        raise FileExistsError(f"report --out: {out} holds an index.html that hccepose did not write (no "
                              f"{OWNED_MARKER}); refusing to overwrite it: choose another --out")
    mark_owned(out, MADE_BY)
    title = f"hccepose report: {inputs.pred_dir.resolve().name}"
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    body = [
        f"<h1>{_esc(title)}</h1>",
        f"<p>Predictions: {_esc(inputs.pred_dir)}<br>Dataset: {_esc(inputs.dataset or '–')}, split "
        f"{_esc(inputs.split or '–')}<br>Written {_esc(now)}</p>",
        *(_note(n) for n in inputs.notes),
        section_run(inputs),
        section_scores(inputs.scores),
        section_curves(inputs.scores, out),
        section_samples(inputs, out, samples),
        section_timings(inputs.timings),
    ]
    page = ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{_esc(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
            + "\n".join(body) + "\n</body>\n</html>\n")
    index = out / "index.html"
    atomic_write_text(index, page)
    return index

