"""The pose confidence: the share of the usable pixels whose prediction the pose explains, times how firmly the
pose is determined by them.

A pixel agrees with a pose (R, t) when its front and its back point both reproject within ``CONF_TOLERANCE``
times the object's apparent size s (the RMS distance of the usable pixels' image points from their centroid),
and, for bf / bfu, the front point is not behind the back point by more than that tolerance (at the point's
depth, in mm). The tolerance is relative to the object's size in the image because ADD(-S) < 0.1 d is, so the
confidence reads the same for a near and a far object.

A network's pose errors are mostly along the viewing ray (the depth comes from the predicted points' scale), and
the agreement cannot see those. So the share is divided by 1 + (c + m) / ``POSE_SPREAD``, both over the points'
extent (twice their RMS distance from their centroid, a stand-in for the diameter):

- c, the pose's expected displacement of the points (RMS over the agreeing pixels' points, from the
  object-space least-squares covariance sigma^2 (J^T J)^-1 at the pose): how loosely the points hold the pose;
- m, how far the pose is from the robust fit of all its scored points (:func:`refit_displacement`): a pose that
  a fit on a subset of the evidence left biased (a tight inlier set, a hypothesis never refined) moves, a pose
  at the robust optimum does not. Fits on a tight inlier set miss by 0.1-0.3 d and their robust refit moves
  them by about that much, so m separates them from the right poses (benchmarks/RESULTS.md, PnP).

``confidence`` is in [0, 1].

Degenerate inputs are recognised before any sampling (:func:`degenerate_reason`): fewer than ``MIN_PIXELS``
usable pixels, image points on one line, object points on one line or at one place.
"""

from __future__ import annotations

import numba
import numpy as np

from hccepose.pnp.correspondences import DenseCorrespondences
from hccepose.pnp.inliers import reprojection_errors
from hccepose.pnp.refine import _object_space_normal_equations, cauchy_weights, pixel_rays, refine_pose, robust_scale

#: A pixel agrees when its points reproject within this share of the object's apparent size (see above).
CONF_TOLERANCE = 0.15

#: The pose's expected displacement (over the points' extent) at which the confidence halves (chosen on the
#: demo networks' val splits with benchmarks/pnp_on_demo.py; benchmarks/RESULTS.md).
POSE_SPREAD = 0.05

#: The robust refit of :func:`refit_displacement`: at most this many scored points (an even stride), this many
#: Levenberg-Marquardt steps, stopping when a step lowers the cost by less than ``REFIT_TOL`` of it: the
#: smallest refit that separated right from wrong poses on benchmarks/pnp.py's validation seeds (2, 3), at a
#: small share of a solve's time (benchmarks/RESULTS.md).
REFIT_POINTS = 1024
REFIT_STEPS = 5
REFIT_TOL = 1e-4

#: Fewest usable pixels from which a pose is attempted.
MIN_PIXELS = 6

#: Point sets whose second principal extent is below this share of the first are collinear.
_FLAT = 1e-3


@numba.njit(cache=True, nogil=True)
def _rms_radius(pts) -> float:
    """RMS distance of the points (N, D) from their centroid."""
    n, d = pts.shape
    total = 0.0
    for k in range(d):
        mean = 0.0
        for i in range(n):
            mean += pts[i, k]
        mean /= n
        for i in range(n):
            total += (pts[i, k] - mean) ** 2
    return np.sqrt(total / n)


def apparent_size(uv: np.ndarray) -> float:
    """RMS distance (px) of the image points from their centroid."""
    return float(_rms_radius(np.ascontiguousarray(uv, np.float64))) if len(uv) else float("nan")


@numba.njit(cache=True, nogil=True)
def _camera_moments(R, t, pts, w, out):
    """Adds to ``out`` (10,) the weighted sums of 1, x_cam (3) and x_cam x_cam^T (the 6 upper entries) over the
    points (N, 3) at x_cam = R x + t."""
    for i in range(pts.shape[0]):
        wi = w[i]
        if wi == 0.0:
            continue
        X = R[0, 0] * pts[i, 0] + R[0, 1] * pts[i, 1] + R[0, 2] * pts[i, 2] + t[0]
        Y = R[1, 0] * pts[i, 0] + R[1, 1] * pts[i, 1] + R[1, 2] * pts[i, 2] + t[1]
        Z = R[2, 0] * pts[i, 0] + R[2, 1] * pts[i, 1] + R[2, 2] * pts[i, 2] + t[2]
        out[0] += wi
        out[1] += wi * X
        out[2] += wi * Y
        out[3] += wi * Z
        out[4] += wi * X * X
        out[5] += wi * X * Y
        out[6] += wi * X * Z
        out[7] += wi * Y * Y
        out[8] += wi * Y * Z
        out[9] += wi * Z * Z


def _second_extent(points: np.ndarray) -> tuple[float, float]:
    """Largest and second principal standard deviations of a point set."""
    c = points - points.mean(0)
    ev = np.sort(np.linalg.eigvalsh(c.T @ c / len(points)))[::-1]
    ev = np.sqrt(np.maximum(ev, 0.0))
    return float(ev[0]), float(ev[1])


def degenerate_reason(corr: DenseCorrespondences) -> str:
    """Why no pose can be had from ``corr`` ("" when a pose can be tried)."""
    if corr.n_pixels < MIN_PIXELS:
        return f"fewer than {MIN_PIXELS} usable pixels ({corr.n_pixels})"
    s1, s2 = _second_extent(corr.uv[:: max(1, len(corr.uv) // 512)])
    if not s2 > _FLAT * s1:
        return "degenerate input: the usable pixels lie on one image line"
    s1, s2 = _second_extent(corr.score_xyz[:: max(1, len(corr.score_xyz) // 512)])
    if s1 == 0.0:
        return "degenerate input: all object points coincide"
    if not s2 > _FLAT * s1:
        return "degenerate input: the object points lie on one line"
    return ""


def _spread_and_extent(R, t, K, point_sets, uv, weights) -> tuple[float, float]:
    """(:func:`pose_spread`, twice the points' weighted RMS distance from their centroid) in mm, over the point
    sets (each (N, 3), all seen at the image points uv (N, 2) with the weights (N,))."""
    R, t = np.ascontiguousarray(R, np.float64), np.ascontiguousarray(t, np.float64).ravel()
    w = np.ascontiguousarray(weights, np.float64)
    rays = pixel_rays(K, uv)
    JtJ, cost, sums = np.zeros((6, 6)), 0.0, np.zeros(10)
    for pts in point_sets:
        pts = np.ascontiguousarray(pts, np.float64)
        J, _, c = _object_space_normal_equations(R, t, rays, pts, w)
        JtJ, cost = JtJ + J, cost + c
        _camera_moments(R, t, pts, w, sums)
    n = sums[0]
    if n <= 6.0:
        return float("inf"), 0.0
    m = sums[1:4] / n
    S = np.array([[sums[4], sums[5], sums[6]], [sums[5], sums[7], sums[8]], [sums[6], sums[8], sums[9]]]) / n
    extent = 2.0 * float(np.sqrt(max(np.trace(S) - m @ m, 0.0)))
    try:
        cov = cost / (n - 6.0) * np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        return float("inf"), extent
    A, B, C = cov[:3, :3], cov[:3, 3:], cov[3:, 3:]
    v = np.array([B[2, 1] - B[1, 2], B[0, 2] - B[2, 0], B[1, 0] - B[0, 1]])  # E[dt x w]
    msd = np.trace(S) * np.trace(A) - np.trace(A @ S) + 2.0 * m @ v + np.trace(C)
    return (float(np.sqrt(msd)) if msd >= 0.0 and np.isfinite(msd) else float("inf")), extent


def pose_spread(R: np.ndarray, t: np.ndarray, K: np.ndarray, xyz: np.ndarray, uv: np.ndarray,
                weights: np.ndarray) -> float:
    """Expected RMS displacement (mm) of the points ``xyz`` under the pose's uncertainty: the covariance
    sigma^2 (J^T W J)^-1 of the object-space least squares at (R, t) (sigma^2 its weighted residual variance),
    propagated to x_cam = R x + t through d x_cam = w x x_cam + dt and averaged over the weighted points in
    closed form. inf when the points do not determine the pose."""
    return _spread_and_extent(R, t, K, [xyz], uv, weights)[0]


def refit_displacement(R: np.ndarray, t: np.ndarray, K: np.ndarray, corr: DenseCorrespondences) -> float:
    """RMS displacement (mm) of the scored points between the pose (R, t) and one robust refit from it: a
    Cauchy-weighted object-space fit (:func:`~hccepose.pnp.refine.refine_pose`) of up to ``REFIT_POINTS`` of the
    scored points, its scale from their reprojection errors below ``CONF_TOLERANCE`` times the apparent size;
    inf when no point is that close."""
    stride = max(1, -(-len(corr.score_xyz) // REFIT_POINTS))
    xyz = np.ascontiguousarray(corr.score_xyz[::stride], np.float64)
    uv = np.ascontiguousarray(corr.score_uv[::stride], np.float64)
    e, _ = reprojection_errors(R, t, K, xyz, uv)
    sigma = robust_scale(e, CONF_TOLERANCE * apparent_size(corr.uv))
    if not (np.isfinite(sigma) and sigma > 0.0):
        return float("inf")
    w = cauchy_weights(e, sigma)
    if np.count_nonzero(w) < MIN_PIXELS:
        return float("inf")
    R2, t2 = refine_pose(R, t, K, xyz, uv, REFIT_STEPS, "object", weights=w, tol=REFIT_TOL)
    moved = xyz @ (R2 - R).T + (t2 - np.ravel(t))
    d = float(np.sqrt(np.mean(np.sum(moved**2, axis=1))))
    return d if np.isfinite(d) else float("inf")


def pose_confidence(R: np.ndarray, t: np.ndarray, K: np.ndarray, corr: DenseCorrespondences) -> float:
    """Share of the usable pixels that agree with the pose (R, t), divided by the pose-spread factor
    1 + (c + m) / ``POSE_SPREAD`` (see the module docstring)."""
    tol = CONF_TOLERANCE * apparent_size(corr.uv)
    e_front, z_front = reprojection_errors(R, t, K, corr.last, corr.uv)
    e_back, z_back = reprojection_errors(R, t, K, corr.first, corr.uv)
    ok = (e_front < tol) & (e_back < tol)
    if corr.strategy in ("bf", "bfu"):
        ok &= z_front <= z_back + tol * np.maximum(z_back, 0.0) / K[0, 0]
    n_ok = int(np.count_nonzero(ok))
    if n_ok == 0:
        return 0.0
    spread, extent = _spread_and_extent(R, t, K, (corr.last, corr.first), corr.uv, ok.astype(np.float64))
    if not (extent > 0.0 and np.isfinite(spread)):
        return 0.0
    moved = refit_displacement(R, t, K, corr)  # only for a pose the points determine
    if not np.isfinite(moved):
        return 0.0
    return n_ok / ok.size / (1.0 + ((spread + moved) / extent) / POSE_SPREAD)
