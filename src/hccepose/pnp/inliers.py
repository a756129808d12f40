"""The one reprojection-inlier test (numba): a point is an inlier of a pose when it lies in front of the camera
and reprojects within the threshold, tested branch-free as |P x - uv w|^2 < thr^2 w^2 (no division)."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, fastmath=True)
def _inlier_kernel(Rs, ts, K, xyz, uv, thr2, mask_out):
    """Inlier counts (H,) of every pose over all points; with ``mask_out`` of length len(xyz) (H == 1) also the
    per-point test. Branch-free inner loop, so it vectorises."""
    nh = Rs.shape[0]
    m = xyz.shape[0]
    write = mask_out.shape[0] == m
    counts = np.zeros(nh, np.int64)
    x, y, z = xyz[:, 0].copy(), xyz[:, 1].copy(), xyz[:, 2].copy()
    u, v = uv[:, 0].copy(), uv[:, 1].copy()
    for h in range(nh):
        P = K @ np.hstack((Rs[h], ts[h].reshape(3, 1)))
        p00, p01, p02, p03 = P[0, 0], P[0, 1], P[0, 2], P[0, 3]
        p10, p11, p12, p13 = P[1, 0], P[1, 1], P[1, 2], P[1, 3]
        p20, p21, p22, p23 = P[2, 0], P[2, 1], P[2, 2], P[2, 3]
        c = 0
        for i in range(m):
            w = p20 * x[i] + p21 * y[i] + p22 * z[i] + p23
            du = p00 * x[i] + p01 * y[i] + p02 * z[i] + p03 - u[i] * w
            dv = p10 * x[i] + p11 * y[i] + p12 * z[i] + p13 - v[i] * w
            ok = (w > 0.0) & (du * du + dv * dv < thr2 * w * w)
            c += ok
            if write:
                mask_out[i] = ok
        counts[h] = c
    return counts


def count_inliers(Rs: np.ndarray, ts: np.ndarray, K: np.ndarray, xyz: np.ndarray, uv: np.ndarray,
                  threshold_px: float) -> np.ndarray:
    """(H,) inlier counts of poses (Rs (H, 3, 3), ts (H, 3)) over the points xyz (M, 3) with image points uv."""
    return _inlier_kernel(Rs, ts, K, xyz, uv, float(threshold_px) ** 2, np.empty(0, np.bool_))


def inlier_mask(R: np.ndarray, t: np.ndarray, K: np.ndarray, xyz: np.ndarray, uv: np.ndarray,
                threshold_px: float) -> np.ndarray:
    """(M,) bool: in front of the camera and reprojected within threshold_px at the pose (R, t)."""
    out = np.empty(xyz.shape[0], np.bool_)
    Rs = np.ascontiguousarray(R, np.float64).reshape(1, 3, 3)
    ts = np.ascontiguousarray(t, np.float64).reshape(1, 3)
    _inlier_kernel(Rs, ts, K, xyz, uv, float(threshold_px) ** 2, out)
    return out
