"""Scores by visibility: BOP19 AR parts and ADD(-S) recall of the GT instances whose visib_fract
(scene_gt_info) falls in each bin.

The matching is the one the overall scores use (:func:`matching.matched_columns` over all GT instances of a
target, estimates by decreasing score); a bin's recall is the share of its GT instances that were matched.
Target instances without a GT column (inst_count above the GT instances found) are in no bin.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hccepose.evaluate import matching

#: [lo, hi) bins of visib_fract; the last one includes 1.0
VISIB_BINS: tuple[tuple[float, float], ...] = ((0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0))


def bin_label(lo: float, hi: float, last: bool) -> str:
    """``[0, 0.25)``, ..., ``[0.75, 1]`` (the last bin closed)."""
    return f"[{lo:g}, {hi:g}{']' if last else ')'}"


def bin_index(visib: float, bins: Sequence[tuple[float, float]] = VISIB_BINS) -> int | None:
    """The bin holding ``visib`` (the last bin includes its upper end), or None outside every bin."""
    for i, (lo, hi) in enumerate(bins):
        if lo <= visib < hi or (i == len(bins) - 1 and visib == hi):
            return i
    return None


def _column_bins(t: matching.TargetErrors, bins) -> np.ndarray:
    """Bin index of each GT column (-1: no visibility known or outside the bins)."""
    n = t.mssd.shape[1]
    if len(t.gt_visib) != n:
        return np.full(n, -1)
    return np.array([-1 if (b := bin_index(float(v), bins)) is None else b for v in t.gt_visib], dtype=int)


def _matched_per_bin(targets, columns, table: str, threshold_of, n_bins: int, tau_index=None) -> np.ndarray:
    """Matched GT instances per bin at one threshold."""
    counts = np.zeros(n_bins)
    for t, col_bins in zip(targets, columns):
        errors = getattr(t, table)
        if tau_index is not None:
            errors = errors[..., tau_index]
        matched = matching.matched_columns(errors, threshold_of(t))
        np.add.at(counts, col_bins[matched & (col_bins >= 0)], 1)
    return counts


def _mean_recall(targets, columns, table, thresholds, totals, tau_range=(None,)) -> np.ndarray:
    """Recall per bin averaged over thresholds (and VSD taus); NaN for an empty bin."""
    recalls = [_matched_per_bin(targets, columns, table, th, len(totals), tau) for tau in tau_range
               for th in thresholds]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.mean(recalls, axis=0) / totals


def scores_by_visibility(targets: Sequence[matching.TargetErrors], with_vsd: bool = True,
                         bins: Sequence[tuple[float, float]] = VISIB_BINS) -> dict[str, dict]:
    """Per bin label: ``visib`` [lo, hi], ``instances`` (GT instances in the bin), ``bop19`` {AR_MSSD, AR_MSPD,
    AR_VSD (with VSD), AR} and ``add_s`` {recall_0.1d}; NaN scores for an empty bin."""
    targets = list(targets)
    columns = [_column_bins(t, bins) for t in targets]
    n = len(bins)
    totals = np.zeros(n)
    for col_bins in columns:
        np.add.at(totals, col_bins[col_bins >= 0], 1)
    mssd = _mean_recall(targets, columns, "mssd", [lambda t, th=th: th * t.diameter for th in matching.MSSD_THETAS],
                        totals)
    mspd = _mean_recall(targets, columns, "mspd", [lambda t, th=th: th for th in matching.MSPD_THETAS], totals)
    parts = {"AR_MSSD": mssd, "AR_MSPD": mspd}
    if with_vsd:
        parts["AR_VSD"] = _mean_recall(targets, columns, "vsd", [lambda t, th=th: th for th in matching.VSD_THETAS],
                                       totals, tau_range=range(len(matching.VSD_TAUS)))
    parts["AR"] = np.mean(list(parts.values()), axis=0)
    add_hits = np.zeros(n)
    for t, col_bins in zip(targets, columns):
        hit = matching.assigned_errors(t.add, t.add.shape[1]) < 0.1 * t.diameter
        np.add.at(add_hits, col_bins[hit & (col_bins >= 0)], 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        add_recall = add_hits / totals
    out = {}
    for i, (lo, hi) in enumerate(bins):
        out[bin_label(lo, hi, i == n - 1)] = {
            "visib": [float(lo), float(hi)], "instances": int(totals[i]),
            "bop19": {k: float(v[i]) for k, v in parts.items()}, "add_s": {"recall_0.1d": float(add_recall[i])},
        }
    return out
