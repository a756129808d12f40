"""Camera intrinsics: the one validator of a pinhole K (OpenCV / BOP form, pixel centres at integer points)."""

from __future__ import annotations

import numpy as np


def check_intrinsics(K, name: str = "K") -> np.ndarray:
    """``K`` as a float64 (3, 3) array of the form [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 and
    every entry finite; ValueError naming ``name`` otherwise."""
    try:
        K = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a 3x3 numeric matrix: {exc}") from exc
    if K.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError(f"{name} contains NaN or inf")
    if not (K[0, 0] > 0 and K[1, 1] > 0) or K[1, 0] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        raise ValueError(f"{name} must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {K.tolist()}")
    return K
