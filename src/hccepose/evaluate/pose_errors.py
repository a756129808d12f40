"""Pose error functions, as the BOP toolkit defines them (our own implementation).

All poses map model to camera (mm); ``points`` are model vertices (N, 3); ``symmetries`` is the list of
(R_s, t_s) from :func:`hccepose.core.geometry.symmetry_transforms` (identity included), or a
:class:`~hccepose.core.geometry.FullRotation` for a sphere-like object: MSSD / MSPD are then the minimum over
every rotation about its centre c (:func:`full_rotation_errors`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from hccepose.core.geometry import FullRotation, rotation_about_axis, transform_points

Pose = tuple[np.ndarray, np.ndarray]
Symmetries = Sequence[tuple[np.ndarray, np.ndarray]]


def stack_symmetries(symmetries: Symmetries) -> tuple[np.ndarray, np.ndarray]:
    """(R_s, t_s) pairs -> arrays (S, 3, 3) and (S, 3); stack once per object and reuse."""
    if len(symmetries) == 0:
        raise ValueError("symmetries must contain at least the identity")
    Rs = np.stack([np.asarray(R, dtype=np.float64) for R, _ in symmetries])
    ts = np.stack([np.asarray(t, dtype=np.float64).reshape(3) for _, t in symmetries])
    return Rs, ts


def _symmetric_gt_points(R_gt, t_gt, points, Rs: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """GT-posed points under every symmetry, shape (S, N, 3): R_g (R_s x + t_s) + t_g, as one matrix product."""
    R_all = np.asarray(R_gt) @ Rs  # (S, 3, 3): R_g R_s
    t_all = ts @ np.asarray(R_gt).T + np.asarray(t_gt).reshape(1, 3)  # (S, 3): R_g t_s + t_g
    S = len(Rs)
    stacked = R_all.transpose(2, 0, 1).reshape(3, S * 3)  # [k, s*3 + i] = R_all[s, i, k]
    return (points @ stacked).reshape(len(points), S, 3).transpose(1, 0, 2) + t_all[:, None, :]


def add(R_e, t_e, R_g, t_g, points) -> float:
    """ADD: mean distance between corresponding model points under the two poses."""
    diff = transform_points(R_e, t_e, points) - transform_points(R_g, t_g, points)
    return float(np.linalg.norm(diff, axis=1).mean())


def adi(R_e, t_e, R_g, t_g, points) -> float:
    """ADD-S (ADI): mean over GT-posed points of the distance to the nearest estimated-posed point."""
    est = transform_points(R_e, t_e, points)
    gt = transform_points(R_g, t_g, points)
    dist, _ = cKDTree(est).query(gt, k=1)
    return float(dist.mean())


def _project_cam(K: np.ndarray, cam_points: np.ndarray) -> np.ndarray:
    uvw = cam_points @ np.asarray(K, dtype=np.float64).T
    return uvw[..., :2] / uvw[..., 2:3]


def mssd_mspd(R_e, t_e, R_g, t_g, K, points, symmetries, chunk: int = 128) -> tuple[float, float]:
    """MSSD (mm) and MSPD (px, not yet scaled by 640 / image width) in one pass over the symmetries, given as a
    list of (R_s, t_s) or as the arrays of :func:`stack_symmetries`. With ``K=None`` only MSSD (MSPD is NaN)."""
    if isinstance(symmetries, FullRotation):
        return full_rotation_errors(R_e, t_e, R_g, t_g, K, points, symmetries.centre)
    is_stacked = isinstance(symmetries, tuple) and len(symmetries) == 2 and np.ndim(symmetries[0]) == 3
    Rs, ts = symmetries if is_stacked else stack_symmetries(symmetries)
    est = transform_points(R_e, t_e, points)
    est_uv = None if K is None else _project_cam(K, est)
    best_3d, best_2d = np.inf, np.inf
    for start in range(0, len(Rs), chunk):
        gts = _symmetric_gt_points(R_g, t_g, points, Rs[start : start + chunk], ts[start : start + chunk])
        best_3d = min(best_3d, float(((gts - est[None]) ** 2).sum(axis=2).max(axis=1).min()))
        if est_uv is not None:
            best_2d = min(best_2d, float(((_project_cam(K, gts) - est_uv[None]) ** 2).sum(axis=2).max(axis=1).min()))
    return float(np.sqrt(best_3d)), (float(np.sqrt(best_2d)) if est_uv is not None else float("nan"))


def full_rotation_errors(R_e, t_e, R_g, t_g, K, points, centre) -> tuple[float, float]:
    """MSSD (mm) and MSPD (px; NaN with ``K=None``) of an object symmetric under every rotation about ``centre``
    (model frame, mm): the minimum over rotations R_s about it of the largest distance.

    With y = R_e (x - c) and the posed centres c_e = R_e c + t_e, c_g = R_g c + t_g, the GT point of x under a
    symmetry is c_g + Q y for some rotation Q (all Q occur). MSSD: Q = I gives |c_e - c_g| for every point,
    and no Q does better when the points are centrally symmetric about c (of y and -y one is at least that
    far), so MSSD = |c_e - c_g|. MSPD has no closed form: the largest image distance
    max_y |pi(c_e + y) - pi(c_g + Q y)| is minimised over Q (rotation vector, Nelder-Mead from Q = I and
    from small turns about the three axes), which bounds it from above; it lies between the image distance of
    the two projected point sets (Hausdorff) and its value at Q = I."""
    from scipy.optimize import minimize

    R_e, R_g = np.asarray(R_e, dtype=np.float64), np.asarray(R_g, dtype=np.float64)
    c = np.asarray(centre, dtype=np.float64).reshape(3)
    c_e = R_e @ c + np.asarray(t_e, dtype=np.float64).reshape(3)
    c_g = R_g @ c + np.asarray(t_g, dtype=np.float64).reshape(3)
    mssd_value = float(np.linalg.norm(c_e - c_g))
    if K is None:
        return mssd_value, float("nan")
    y = (np.asarray(points, dtype=np.float64) - c) @ R_e.T
    est_uv = _project_cam(K, c_e + y)

    def worst(w: np.ndarray) -> float:
        angle = float(np.linalg.norm(w))
        Q = rotation_about_axis(w, angle) if angle > 0 else np.eye(3)
        return float(((_project_cam(K, c_g + y @ Q.T) - est_uv) ** 2).sum(axis=1).max())

    best = worst(np.zeros(3))
    if best > 0:
        for start in (np.zeros(3), *(0.05 * e for e in np.eye(3))):
            res = minimize(worst, start, method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-9,
                                                                         "maxiter": 600})
            best = min(best, float(res.fun))
    return mssd_value, float(np.sqrt(best))


def mssd(R_e, t_e, R_g, t_g, points, symmetries: Symmetries) -> float:
    """Maximum Symmetry-Aware Surface Distance (mm)."""
    return mssd_mspd(R_e, t_e, R_g, t_g, None, points, symmetries)[0]


def mspd(R_e, t_e, R_g, t_g, K, points, symmetries: Symmetries) -> float:
    """Maximum Symmetry-Aware Projection Distance (pixels, not yet scaled by 640 / image width)."""
    return mssd_mspd(R_e, t_e, R_g, t_g, K, points, symmetries)[1]


def distance_scale(K: np.ndarray, height: int, width: int) -> np.ndarray:
    """Per-pixel factor turning z-depth into the distance from the camera centre: sqrt(x'^2 + y'^2 + 1)."""
    u = (np.arange(width, dtype=np.float64) - K[0, 2]) / K[0, 0]
    v = (np.arange(height, dtype=np.float64) - K[1, 2]) / K[1, 1]
    return np.sqrt(u[None, :] ** 2 + v[:, None] ** 2 + 1.0)


def depth_to_distance(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Convert a z-depth image to distances from the camera centre (BOP's VSD works on distances)."""
    return depth.astype(np.float64) * distance_scale(K, *depth.shape)


def vsd(
    depth_est: np.ndarray,
    depth_gt: np.ndarray,
    depth_test: np.ndarray,
    K: np.ndarray,
    delta: float,
    taus: Sequence[float],
) -> np.ndarray:
    """Visible Surface Discrepancy for each tau (absolute, mm), BOP19 visibility ('bop19' mode).

    ``depth_est``/``depth_gt`` are the model's rendered z-depth at the estimated and GT pose (0 where the model
    is absent), ``depth_test`` the test image's depth (0 where unknown).
    """
    scale = distance_scale(K, *depth_test.shape)
    return vsd_from_distances(depth_est * scale, depth_gt * scale, depth_test * scale, delta, taus)


def vsd_from_distances(dist_est: np.ndarray, dist_gt: np.ndarray, dist_test: np.ndarray, delta: float,
                       taus: Sequence[float]) -> np.ndarray:
    """:func:`vsd` on distance images (convert each image once with :func:`distance_scale` and reuse it)."""
    test_unknown = dist_test == 0
    visib_gt = ((dist_gt - dist_test <= delta) | test_unknown) & (dist_gt > 0)
    visib_est = (((dist_est - dist_test <= delta) | test_unknown) & (dist_est > 0)) | (visib_gt & (dist_est > 0))
    inter = visib_gt & visib_est
    union_count = int(np.count_nonzero(visib_gt | visib_est))
    if union_count == 0:
        return np.ones(len(taus))
    not_inter = union_count - int(np.count_nonzero(inter))
    diffs = np.abs(dist_gt[inter] - dist_est[inter])
    return np.array([(np.count_nonzero(diffs >= tau) + not_inter) / union_count for tau in taus])


def rotation_error_deg(R_e, R_g) -> float:
    """Geodesic angle between two rotations, degrees."""
    cos = (np.trace(np.asarray(R_e).T @ np.asarray(R_g)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def translation_error(t_e, t_g) -> float:
    """Euclidean distance between translations (mm)."""
    return float(np.linalg.norm(np.asarray(t_e).reshape(3) - np.asarray(t_g).reshape(3)))
