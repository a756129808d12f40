"""The BOP19 protocol: per-target error tables, greedy matching and recalls (pure numpy, no IO)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

# BOP19 thresholds.
VSD_TAUS = tuple(np.round(np.arange(0.05, 0.51, 0.05), 2))  # x diameter
VSD_THETAS = tuple(np.round(np.arange(0.05, 0.51, 0.05), 2))
MSSD_THETAS = tuple(np.round(np.arange(0.05, 0.51, 0.05), 2))  # x diameter
MSPD_THETAS = tuple(float(v) for v in range(5, 51, 5))  # px, after scaling by 640 / image width
ADD_AUC_MAX_MM = 100.0


@dataclass
class TargetErrors:
    """Errors of the kept estimates of one (scene, image, object) target against its valid GT instances.

    Rows are estimates sorted by decreasing score (at most inst_count of them), columns valid GT instances.
    ``vsd`` has a third axis over VSD_TAUS; ``mspd`` is already scaled by 640 / image width.
    """

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int
    diameter: float
    scores: np.ndarray
    mssd: np.ndarray
    mspd: np.ndarray
    vsd: np.ndarray | None = None
    add: np.ndarray | None = None  # ADD for asymmetric objects, ADI for symmetric ones ("ADD(-S)")
    adi: np.ndarray | None = None
    gt_ids: list[int] = field(default_factory=list)
    gt_visib: list[float] = field(default_factory=list)  # visib_fract (scene_gt_info) of each GT column
    est_poses: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (R, t) of each row


def matched_columns(errors: np.ndarray, threshold: float) -> np.ndarray:
    """Match estimates (rows, by decreasing score) to GTs (columns): each estimate takes the unmatched GT with
    the lowest error if that error is below ``threshold`` (strict). Returns, per GT column, whether it was
    matched."""
    taken = np.zeros(errors.shape[1] if errors.ndim == 2 else 0, dtype=bool)
    if errors.size == 0:
        return taken
    for row in errors:
        candidates = np.where(~taken & (row < threshold), row, np.inf)
        best = int(np.argmin(candidates))
        if np.isfinite(candidates[best]):
            taken[best] = True
    return taken


def greedy_match(errors: np.ndarray, threshold: float) -> int:
    """The number of GTs matched by :func:`matched_columns`."""
    return int(matched_columns(errors, threshold).sum())


def assignment(errors: np.ndarray, n_gt: int) -> np.ndarray:
    """Greedy matching without a threshold: estimates (rows, by decreasing score) each take the unmatched GT
    column with the lowest finite error. Returns, per row, its column (-1: none left)."""
    cols = np.full(errors.shape[0] if errors.ndim == 2 else 0, -1, dtype=int)
    taken = np.zeros(n_gt, dtype=bool)
    if errors.size == 0:
        return cols
    for i, row in enumerate(errors):
        candidates = np.where(taken, np.inf, row)
        best = int(np.argmin(candidates))
        if np.isfinite(candidates[best]):
            taken[best] = True
            cols[i] = best
    return cols


def assigned_errors(errors: np.ndarray, n_gt: int) -> np.ndarray:
    """Per valid GT, the error of the estimate assigned to it by :func:`assignment`; inf where none is."""
    out = np.full(n_gt, np.inf)
    for i, j in enumerate(assignment(errors, n_gt)):
        if j >= 0:
            out[j] = errors[i, j]
    return out


def _recall(targets: Sequence[TargetErrors], table: str, threshold_of, tau_index: int | None = None) -> float:
    total = sum(t.inst_count for t in targets)
    if total == 0:
        return float("nan")
    matched = 0
    for t in targets:
        errors = getattr(t, table)
        if errors is None:
            raise ValueError(f"target (scene {t.scene_id}, image {t.im_id}, obj {t.obj_id}) has no {table} errors")
        if tau_index is not None:
            errors = errors[..., tau_index]
        matched += greedy_match(errors, threshold_of(t))
    return matched / total


def bop19_scores(targets: Sequence[TargetErrors], with_vsd: bool = True) -> dict[str, float]:
    """AR_VSD, AR_MSSD, AR_MSPD and AR (their mean; without VSD the mean of the other two, flagged)."""
    ar_mssd = float(np.mean([_recall(targets, "mssd", lambda t, th=th: th * t.diameter) for th in MSSD_THETAS]))
    ar_mspd = float(np.mean([_recall(targets, "mspd", lambda t, th=th: th) for th in MSPD_THETAS]))
    scores = {"AR_MSSD": ar_mssd, "AR_MSPD": ar_mspd}
    if with_vsd:
        recalls = [
            _recall(targets, "vsd", lambda t, th=th: th, tau_index=i)
            for i in range(len(VSD_TAUS))
            for th in VSD_THETAS
        ]
        scores["AR_VSD"] = float(np.mean(recalls))
        scores["AR"] = float(np.mean([scores["AR_VSD"], ar_mssd, ar_mspd]))
    else:
        scores["AR"] = float(np.mean([ar_mssd, ar_mspd]))
    return scores


def add_scores(targets: Sequence[TargetErrors], table: str) -> dict[str, float]:
    """Recall at 0.1 x diameter and AUC (accuracy-threshold area for 0..100 mm, normalised to [0, 1]) of an
    ADD-type error table, with one fixed greedy assignment of estimates to GT instances."""
    per_gt = []
    for t in targets:
        errors = getattr(t, table)
        per_target = assigned_errors(errors, errors.shape[1])
        missing = max(0, t.inst_count - len(per_target))  # targets without a valid GT column count as misses
        per_gt.append((np.concatenate([per_target, np.full(missing, np.inf)]), t.diameter))
    if not per_gt or sum(len(e) for e, _ in per_gt) == 0:
        return {"recall_0.1d": float("nan"), "auc": float("nan")}
    errors = np.concatenate([e for e, _ in per_gt])
    limits = np.concatenate([np.full(len(e), 0.1 * d) for e, d in per_gt])
    auc = np.clip(1.0 - errors / ADD_AUC_MAX_MM, 0.0, 1.0)
    return {"recall_0.1d": float(np.mean(errors < limits)), "auc": float(np.mean(auc))}


def recall_curves(targets: Sequence[TargetErrors], with_vsd: bool = True) -> dict[str, dict[str, list[float]]]:
    """Recall against threshold for MSSD (x diameter), MSPD (px), VSD (theta, averaged over tau) and the
    ADD(-S) accuracy for 0..100 mm: what the report plots."""
    curves = {
        "mssd": {"thresholds": list(MSSD_THETAS),
                 "recall": [_recall(targets, "mssd", lambda t, th=th: th * t.diameter) for th in MSSD_THETAS]},
        "mspd": {"thresholds": list(MSPD_THETAS),
                 "recall": [_recall(targets, "mspd", lambda t, th=th: th) for th in MSPD_THETAS]},
    }
    if with_vsd:
        tau_range = range(len(VSD_TAUS))
        curves["vsd"] = {
            "thresholds": list(VSD_THETAS),
            "recall": [
                float(np.mean([_recall(targets, "vsd", lambda t, th=th: th, tau_index=i) for i in tau_range]))
                for th in VSD_THETAS
            ],
        }
    per_gt = []
    for t in targets:
        e = assigned_errors(t.add, t.add.shape[1])
        per_gt.append(np.concatenate([e, np.full(max(0, t.inst_count - len(e)), np.inf)]))
    errors = np.concatenate(per_gt) if per_gt else np.zeros(0)
    mm = np.linspace(0.0, ADD_AUC_MAX_MM, 101)
    curves["add_s_mm"] = {"thresholds": mm.tolist(),
                          "recall": [float(np.mean(errors < th)) if len(errors) else float("nan") for th in mm]}
    return curves


def group_by_object(targets: Iterable[TargetErrors]) -> dict[int, list[TargetErrors]]:
    groups: dict[int, list[TargetErrors]] = {}
    for t in targets:
        groups.setdefault(t.obj_id, []).append(t)
    return dict(sorted(groups.items()))
