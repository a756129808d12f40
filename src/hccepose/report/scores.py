"""The report's score sections: the tables overall and per object, the recall-vs-threshold figure and the
scores by visibility (scores.json's ``by_visibility``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hccepose.report.figures import new_figure, save_figure
from hccepose.report.html import esc, fmt, get, img, note, table

# (column header, path into a score block)
POSE_COLUMNS = (
    ("AR", ("bop19", "AR")), ("AR_VSD", ("bop19", "AR_VSD")), ("AR_MSSD", ("bop19", "AR_MSSD")),
    ("AR_MSPD", ("bop19", "AR_MSPD")), ("ADD(-S) 0.1d", ("add_s", "recall_0.1d")), ("ADD(-S) AUC", ("add_s", "auc")),
    ("ADD-S 0.1d", ("adi", "recall_0.1d")), ("ADD-S AUC", ("adi", "auc")), ("segm AP", ("segm", "AP")),
    ("targets", ("targets",)),
)
COORD_COLUMNS = tuple((f"{s} {p}%", ("coords", f"{s}_{p}")) for s in ("front", "back") for p in (2, 5, 10))
VISIBILITY_COLUMNS = (
    ("instances", ("instances",)), ("AR", ("bop19", "AR")), ("AR_VSD", ("bop19", "AR_VSD")),
    ("AR_MSSD", ("bop19", "AR_MSSD")), ("AR_MSPD", ("bop19", "AR_MSPD")), ("ADD(-S) 0.1d", ("add_s", "recall_0.1d")),
)
CURVES = (
    ("vsd", "VSD", "correctness threshold θ"), ("mssd", "MSSD", "threshold (× diameter)"),
    ("mspd", "MSPD", "threshold (px at 640 px width)"), ("add_s_mm", "ADD(-S)", "threshold (mm)"),
)


def _score_rows(scores: dict, columns) -> list[list[str]]:
    rows = [["all"] + [fmt(get(scores, p)) for _, p in columns]]
    per_object = scores.get("per_object") or {}
    for obj in sorted(per_object, key=lambda k: (len(str(k)), str(k))):
        rows.append([f"obj {obj}"] + [fmt(get(per_object[obj], p)) for _, p in columns])
    return rows


def _present(scores: dict, path: tuple[str, ...]) -> bool:
    blocks = [scores, *(scores.get("per_object") or {}).values()]
    return any(get(b, path) is not None for b in blocks)


#: the comparison blocks a demo's scores.json carries beside the main scores: (key, heading)
COMPARISONS = (("oracle_gt_boxes", "Poses from GT boxes (the oracle, for comparison)"),
               ("rgbd", "Poses with depth (RGB-D), from the same boxes"))


def section_scores(scores: dict) -> str:
    """BOP19 AR in large type, the detector's AP, the pose tables (the main scores, then the comparison blocks
    the file has: GT boxes, RGB-D), the coordinate table, notes for what eval did not compute."""
    out = ["<h2>Scores</h2>"]
    ar = get(scores, ("bop19", "AR"))
    blocks = [(heading, scores[key]) for key, heading in COMPARISONS if isinstance(scores.get(key), dict)]
    detector = scores.get("detector") if isinstance(scores.get("detector"), dict) else None
    label = " with the detector's boxes" if detector is not None else ""
    out.append(f'<p class="big">BOP19 AR{esc(label)} = {esc(fmt(ar))}</p>')
    for heading, block in blocks:
        out.append(f"<p>{esc(heading)}: BOP19 AR = {esc(fmt(get(block, ('bop19', 'AR'))))}</p>")
    if detector is not None:
        out.append(section_detector(detector))
    columns = [c for c in POSE_COLUMNS if _present(scores, c[1])]
    if blocks:
        out.append(f"<h3>Poses from {'the detector' if detector is not None else 'the given'}'s boxes</h3>")
    out.append(table(["object"] + [c[0] for c in columns], _score_rows(scores, columns)))
    for heading, block in blocks:
        out.append(f"<h3>{esc(heading)}</h3>")
        out.append(table(["object"] + [c[0] for c in columns], _score_rows(block, columns)))
    out.append(note("ADD(-S): ADD for asymmetric, ADD-S for symmetric objects; recall at 0.1 × diameter and AUC "
                    "over 0..100 mm. ADD-S: ADD-S for every object."))
    if not _present(scores, ("bop19", "AR_VSD")):
        out.append(note("VSD was not computed (no depth): AR is the mean of AR_MSSD and AR_MSPD."))
    if not _present(scores, ("segm", "AP")):
        out.append(note("no segmentation AP (eval ran without the predicted masks' segmentation file)."))
    if _present(scores, ("coords",)):
        out.append("<p>Coordinate accuracy: share of predicted coordinates within p % of the diameter.</p>")
        out.append(table(["object"] + [c[0] for c in COORD_COLUMNS], _score_rows(scores, COORD_COLUMNS)))
    else:
        out.append(note("no coordinate accuracy (eval ran without the coordinate maps)."))
    return "\n".join(out)


def section_detector(detector: dict) -> str:
    """The detector's COCO box AP overall and per object (scores.json's ``detector`` block)."""
    columns = (("AP", ("AP",)), ("AP50", ("AP50",)), ("AP75", ("AP75",)))
    rows = [["all"] + [fmt(get(detector, p)) for _, p in columns]]
    per_object = detector.get("per_object") or {}
    rows += [[f"obj {o}"] + [fmt(get(per_object[o], p)) for _, p in columns] for o in sorted(per_object, key=str)]
    return "\n".join(["<h3>Detector: COCO box AP</h3>", table(["object", "AP", "AP50", "AP75"], rows),
                      note(f"{detector.get('n_gt', '?')} GT boxes (visible fraction >= 0.1) in "
                           f"{detector.get('n_images', '?')} images, {detector.get('n_detections', '?')} "
                           "detections.")])


def section_visibility(scores: dict) -> str:
    """The ``by_visibility`` table: one row per visib_fract bin."""
    out = ["<h2>Scores by visibility</h2>"]
    bins = scores.get("by_visibility")
    if not isinstance(bins, dict) or not bins:
        out.append(note("the scores file has no by_visibility block (written by an older hccepose eval)."))
        return "\n".join(out)
    columns = [c for c in VISIBILITY_COLUMNS if any(get(b, c[1]) is not None for b in bins.values()
                                                    if isinstance(b, dict))]
    rows = [[str(label)] + [fmt(get(block, p)) for _, p in columns] for label, block in bins.items()
            if isinstance(block, dict)]
    out.append(table(["visib_fract"] + [c[0] for c in columns], rows))
    out.append(note("GT instances binned by their visible fraction (scene_gt_info visib_fract); a bin's recall is "
                    "the share of its instances matched by the same greedy matching as the overall scores. "
                    "– : no instance in the bin."))
    return "\n".join(out)


def plot_curves(curves: dict, path: Path) -> Path | None:
    """A 2x2 figure of recall vs threshold (one panel per curve present); None when there is none."""
    present = [c for c in CURVES if isinstance(curves.get(c[0]), dict)]
    if not present:
        return None
    fig = new_figure(9, 7)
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
    return save_figure(fig, path)


def section_curves(scores: dict, out_dir: Path) -> str:
    """The recall-vs-threshold figure (curves.png), or a note."""
    out = ["<h2>Recall vs threshold</h2>"]
    curves = scores.get("curves")
    path = plot_curves(curves, out_dir / "curves.png") if isinstance(curves, dict) else None
    if path is None:
        out.append(note("the scores file has no recall curves."))
    else:
        out.append(img(path.name, "recall vs threshold curves"))
    return "\n".join(out)
