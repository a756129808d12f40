"""Per-instance scores of one prediction, from the evaluator's error tables (the BOP19 protocol of
:mod:`hccepose.evaluate.matching`), so that arms can be paired instance by instance.

Every target contributes ``inst_count`` instances (its valid GT instances, most visible first; a slot without a
valid GT counts as missed, as in the pooled recalls). Per instance:

- ``add_s``: 1 when the estimate greedily assigned to it has ADD(-S) below 0.1 x diameter (the evaluator's
  ``add_s.recall_0.1d`` is their mean);
- ``ar``: the mean over AR_VSD, AR_MSSD and AR_MSPD (without VSD the mean of the other two) of the share of that
  part's thresholds at which it is matched, so the mean over instances is the evaluator's ``bop19.AR``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hccepose.evaluate.matching import (
    MSPD_THETAS,
    MSSD_THETAS,
    VSD_TAUS,
    VSD_THETAS,
    TargetErrors,
    assigned_errors,
    matched_columns,
)

METRICS = ("add_s", "ar")


def _padded(values: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros(n)
    out[: min(n, len(values))] = values[:n]
    return out


def _matched_share(errors: np.ndarray, thresholds: Sequence[float], n: int) -> np.ndarray:
    """Per instance slot, the share of ``thresholds`` at which greedy matching matches it."""
    if not thresholds:
        return np.zeros(n)
    return np.mean([_padded(matched_columns(errors, th).astype(float), n) for th in thresholds], axis=0)


def instance_scores(targets: Sequence[TargetErrors], with_vsd: bool = True) -> dict:
    """``{"keys": ["scene/im/obj/slot", ...], "add_s": [...], "ar": [...]}`` over every target instance."""
    keys: list[str] = []
    add_s: list[np.ndarray] = []
    ar: list[np.ndarray] = []
    for t in targets:
        n = int(t.inst_count)
        keys += [f"{t.scene_id}/{t.im_id}/{t.obj_id}/{k}" for k in range(n)]
        add_err = _padded(assigned_errors(t.add, t.add.shape[1]), n) if t.add.shape[1] else np.full(n, np.inf)
        if t.add.shape[1] < n:
            add_err[t.add.shape[1]:] = np.inf
        add_s.append((add_err < 0.1 * t.diameter).astype(float))
        parts = [_matched_share(t.mssd, [th * t.diameter for th in MSSD_THETAS], n),
                 _matched_share(t.mspd, list(MSPD_THETAS), n)]
        if with_vsd:
            if t.vsd is None:
                raise ValueError(f"target (scene {t.scene_id}, image {t.im_id}, obj {t.obj_id}) has no VSD errors")
            parts.append(np.mean([_matched_share(t.vsd[..., i], list(VSD_THETAS), n)
                                  for i in range(len(VSD_TAUS))], axis=0))
        ar.append(np.mean(parts, axis=0))
    return {"keys": keys, "add_s": [float(v) for v in np.concatenate(add_s or [np.zeros(0)])],
            "ar": [float(v) for v in np.concatenate(ar or [np.zeros(0)])]}
