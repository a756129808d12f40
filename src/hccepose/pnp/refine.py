"""Levenberg-Marquardt refinement of a pose on its inliers, on the object-space or the reprojection error."""

from __future__ import annotations

import numba
import numpy as np

#: What the final Levenberg-Marquardt minimises (see :func:`refine_pose`).
REFINE_ERRORS = ("object", "image")


@numba.njit(cache=True, nogil=True)
def _rodrigues(r0: float, r1: float, r2: float) -> np.ndarray:
    th = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    R = np.eye(3)
    if th < 1e-12:
        R[0, 1], R[0, 2], R[1, 0], R[1, 2], R[2, 0], R[2, 1] = -r2, r1, r2, -r0, -r1, r0
        return R
    kx, ky, kz = r0 / th, r1 / th, r2 / th
    c, s = np.cos(th), np.sin(th)
    v = 1.0 - c
    R[0, 0], R[0, 1], R[0, 2] = c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s
    R[1, 0], R[1, 1], R[1, 2] = ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s
    R[2, 0], R[2, 1], R[2, 2] = kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v
    return R


@numba.njit(cache=True, nogil=True)
def _normal_equations(R, t, K, xyz, uv, wts):
    """J^T J (6, 6), J^T r (6,) and the weighted squared-error sum (weights ``wts``) for the update
    x_cam <- exp([w]) x_cam + dt."""
    JtJ = np.zeros((6, 6))
    Jtr = np.zeros(6)
    cost = 0.0
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    J = np.zeros((2, 6))
    for i in range(xyz.shape[0]):
        X = R[0, 0] * xyz[i, 0] + R[0, 1] * xyz[i, 1] + R[0, 2] * xyz[i, 2] + t[0]
        Y = R[1, 0] * xyz[i, 0] + R[1, 1] * xyz[i, 1] + R[1, 2] * xyz[i, 2] + t[1]
        Z = R[2, 0] * xyz[i, 0] + R[2, 1] * xyz[i, 1] + R[2, 2] * xyz[i, 2] + t[2]
        if Z <= 1e-9:
            continue
        iz = 1.0 / Z
        xn, yn = X * iz, Y * iz
        ru = fx * xn + s * yn + cx - uv[i, 0]
        rv = fy * yn + cy - uv[i, 1]
        wi = wts[i]
        cost += wi * (ru * ru + rv * rv)
        # d(xn, yn)/d(X, Y, Z)
        a0, a2 = iz, -xn * iz
        b1, b2 = iz, -yn * iz
        # d(u, v)/d(X, Y, Z)
        du0, du1, du2 = fx * a0, s * b1, fx * a2 + s * b2
        dv0, dv1, dv2 = 0.0, fy * b1, fy * b2
        # d(X, Y, Z)/dw = -[Xc]_x ; d/dt = I
        J[0, 0] = -du1 * Z + du2 * Y
        J[0, 1] = du0 * Z - du2 * X
        J[0, 2] = -du0 * Y + du1 * X
        J[0, 3], J[0, 4], J[0, 5] = du0, du1, du2
        J[1, 0] = -dv1 * Z + dv2 * Y
        J[1, 1] = dv0 * Z - dv2 * X
        J[1, 2] = -dv0 * Y + dv1 * X
        J[1, 3], J[1, 4], J[1, 5] = dv0, dv1, dv2
        for a in range(6):
            Jtr[a] += wi * (J[0, a] * ru + J[1, a] * rv)
            for b in range(a, 6):
                JtJ[a, b] += wi * (J[0, a] * J[0, b] + J[1, a] * J[1, b])
    for a in range(6):
        for b in range(a):
            JtJ[a, b] = JtJ[b, a]
    return JtJ, Jtr, cost


@numba.njit(cache=True, nogil=True, fastmath=True)
def _object_space_normal_equations(R, t, rays, xyz, wts):
    """As :func:`_normal_equations` for the object-space error: r = P (R X + t), P = I - v v^T, the part of the
    camera point Xc orthogonal to its pixel's unit ray v (mm).

    With J = P M, M = d(Xc)/d(w, dt) = [-[Xc]x | I] and P r = r: J^T r = (Xc x r, r) and, as P is a projection,
    J^T J = M^T M - g g^T with g = M^T v = (Xc x v, v), i.e. the blocks |Xc|^2 I - Xc Xc^T - c c^T, [Xc]x - c v^T
    and I - v v^T (c = Xc x v). The loop accumulates those sums as scalars (it vectorises)."""
    sw = sx0 = sx1 = sx2 = 0.0
    xx00 = xx01 = xx02 = xx11 = xx12 = xx22 = 0.0
    cc00 = cc01 = cc02 = cc11 = cc12 = cc22 = 0.0
    cv00 = cv01 = cv02 = cv10 = cv11 = cv12 = cv20 = cv21 = cv22 = 0.0
    vv00 = vv01 = vv02 = vv11 = vv12 = vv22 = 0.0
    g0 = g1 = g2 = g3 = g4 = g5 = 0.0
    cost = 0.0
    for i in range(xyz.shape[0]):
        w = wts[i]
        X = R[0, 0] * xyz[i, 0] + R[0, 1] * xyz[i, 1] + R[0, 2] * xyz[i, 2] + t[0]
        Y = R[1, 0] * xyz[i, 0] + R[1, 1] * xyz[i, 1] + R[1, 2] * xyz[i, 2] + t[1]
        Z = R[2, 0] * xyz[i, 0] + R[2, 1] * xyz[i, 1] + R[2, 2] * xyz[i, 2] + t[2]
        v0, v1, v2 = rays[i, 0], rays[i, 1], rays[i, 2]
        along = v0 * X + v1 * Y + v2 * Z
        r0, r1, r2 = X - along * v0, Y - along * v1, Z - along * v2
        c0, c1, c2 = Y * v2 - Z * v1, Z * v0 - X * v2, X * v1 - Y * v0
        cost += w * (r0 * r0 + r1 * r1 + r2 * r2)
        sw += w
        sx0 += w * X
        sx1 += w * Y
        sx2 += w * Z
        xx00 += w * X * X
        xx01 += w * X * Y
        xx02 += w * X * Z
        xx11 += w * Y * Y
        xx12 += w * Y * Z
        xx22 += w * Z * Z
        cc00 += w * c0 * c0
        cc01 += w * c0 * c1
        cc02 += w * c0 * c2
        cc11 += w * c1 * c1
        cc12 += w * c1 * c2
        cc22 += w * c2 * c2
        cv00 += w * c0 * v0
        cv01 += w * c0 * v1
        cv02 += w * c0 * v2
        cv10 += w * c1 * v0
        cv11 += w * c1 * v1
        cv12 += w * c1 * v2
        cv20 += w * c2 * v0
        cv21 += w * c2 * v1
        cv22 += w * c2 * v2
        vv00 += w * v0 * v0
        vv01 += w * v0 * v1
        vv02 += w * v0 * v2
        vv11 += w * v1 * v1
        vv12 += w * v1 * v2
        vv22 += w * v2 * v2
        g0 += w * (Y * r2 - Z * r1)
        g1 += w * (Z * r0 - X * r2)
        g2 += w * (X * r1 - Y * r0)
        g3 += w * r0
        g4 += w * r1
        g5 += w * r2
    tr = xx00 + xx11 + xx22
    JtJ = np.empty((6, 6))
    tl = np.array([[tr - xx00 - cc00, -xx01 - cc01, -xx02 - cc02],
                   [-xx01 - cc01, tr - xx11 - cc11, -xx12 - cc12],
                   [-xx02 - cc02, -xx12 - cc12, tr - xx22 - cc22]])
    # sum of w [Xc]x - c v^T
    tr_ = np.array([[-cv00, -sx2 - cv01, sx1 - cv02],
                    [sx2 - cv10, -cv11, -sx0 - cv12],
                    [-sx1 - cv20, sx0 - cv21, -cv22]])
    br = np.array([[sw - vv00, -vv01, -vv02], [-vv01, sw - vv11, -vv12], [-vv02, -vv12, sw - vv22]])
    JtJ[:3, :3], JtJ[:3, 3:], JtJ[3:, :3], JtJ[3:, 3:] = tl, tr_, tr_.T, br
    Jtr = np.array([g0, g1, g2, g3, g4, g5])
    return JtJ, Jtr, cost


@numba.njit(cache=True, nogil=True)
def _rays_kernel(Kinv, uv, out):
    for i in range(uv.shape[0]):
        x = Kinv[0, 0] * uv[i, 0] + Kinv[0, 1] * uv[i, 1] + Kinv[0, 2]
        y = Kinv[1, 0] * uv[i, 0] + Kinv[1, 1] * uv[i, 1] + Kinv[1, 2]
        z = Kinv[2, 0] * uv[i, 0] + Kinv[2, 1] * uv[i, 1] + Kinv[2, 2]
        n = np.sqrt(x * x + y * y + z * z)
        out[i, 0], out[i, 1], out[i, 2] = x / n, y / n, z / n


def pixel_rays(K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, 3) unit viewing rays of image points (N, 2) in the camera frame."""
    out = np.empty((len(uv), 3))
    _rays_kernel(np.linalg.inv(np.asarray(K, np.float64)), np.ascontiguousarray(uv, np.float64), out)
    return out


@numba.njit(cache=True, nogil=True)
def _cholesky_solve6(A, b, out) -> bool:
    """Solve the symmetric positive-definite 6 x 6 system A x = b into ``out``; False when A is not positive
    definite (a rank-deficient problem)."""
    L = np.zeros((6, 6))
    for j in range(6):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, 6):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    y = np.empty(6)
    for i in range(6):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(5, -1, -1):
        s = y[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]
    return True


@numba.njit(cache=True, nogil=True)
def _levenberg_marquardt(R, t, K, uv, rays, xyz, wts, object_error, iterations, tol):
    """The Levenberg-Marquardt loop of :func:`refine_pose` (damping lam (diag(J^T J) + 1e-12), x10 / x0.1)."""
    if object_error:
        JtJ, Jtr, cost = _object_space_normal_equations(R, t, rays, xyz, wts)
    else:
        JtJ, Jtr, cost = _normal_equations(R, t, K, xyz, uv, wts)
    lam = 1e-3
    A = np.empty((6, 6))
    step = np.empty(6)
    for _ in range(iterations):
        for a in range(6):
            for b in range(6):
                A[a, b] = JtJ[a, b]
            A[a, a] += lam * (JtJ[a, a] + 1e-12)
        if not _cholesky_solve6(A, Jtr, step):
            break
        dR = _rodrigues(-step[0], -step[1], -step[2])
        R_new = dR @ R
        t_new = dR @ t - step[3:]
        if object_error:
            JtJ_n, Jtr_n, cost_n = _object_space_normal_equations(R_new, t_new, rays, xyz, wts)
        else:
            JtJ_n, Jtr_n, cost_n = _normal_equations(R_new, t_new, K, xyz, uv, wts)
        if cost_n <= cost:
            converged = cost - cost_n <= tol * max(cost, 1e-300) or np.abs(step).max() < 1e-12
            R, t, JtJ, Jtr, cost = R_new, t_new, JtJ_n, Jtr_n, cost_n
            lam = max(lam / 10.0, 1e-9)
            if converged:
                break
        else:
            lam *= 10.0
            if lam > 1e6:
                break
    return R, t


def refine_pose(
    R: np.ndarray, t: np.ndarray, K: np.ndarray, xyz: np.ndarray, uv: np.ndarray, iterations: int = 10,
    error: str = "object", weights: np.ndarray | None = None, tol: float = 1e-12, rays: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on the (``weights``-weighted, default unweighted) squared error of the given
    correspondences. Stops after ``iterations`` steps or when a step lowers the cost by less than ``tol`` of it.
    ``rays``: the image points' :func:`pixel_rays`, when the caller has them.

    ``error="image"``: the reprojection error (pixels). ``error="object"``: the distance of each camera-frame
    point R X + t from its pixel's viewing ray (mm). The network's errors are in the 3D points X, not in the
    pixel centres; fitting image positions to noisy X is an errors-in-variables regression whose scale (f / z)
    is attenuated by var(X) / (var(X) + var(noise)), so the image error places the object too far. The object
    error takes the noise of X additively and is unbiased (see ``benchmarks/pnp.py`` and ``tests/test_pnp.py``).
    """
    if error not in REFINE_ERRORS:
        raise ValueError(f"error must be one of {REFINE_ERRORS}, got {error!r}")
    R, t = np.array(R, dtype=np.float64), np.array(t, dtype=np.float64).ravel()
    xyz, uv = np.ascontiguousarray(xyz, np.float64), np.ascontiguousarray(uv, np.float64)
    wts = np.ones(len(xyz)) if weights is None else np.ascontiguousarray(weights, np.float64)
    K = np.ascontiguousarray(K, np.float64)
    if error == "object":
        rays = pixel_rays(K, uv) if rays is None else np.ascontiguousarray(rays, np.float64)
    else:
        rays = np.empty((0, 3))
    R, t = _levenberg_marquardt(R, t, K, uv, rays, xyz, wts, error == "object", int(iterations), float(tol))
    # re-orthonormalise (products of rotations drift by rounding only)
    u, _, vt = np.linalg.svd(R)
    return u @ vt, t


#: Cauchy scale in units of the residual scale sigma (95 % efficiency under Gaussian noise).
CAUCHY_C = 2.385

#: Points with a reprojection error beyond this many Cauchy scales get weight 0 in the robust refinement.
CUT_SCALES = 1.5


def robust_scale(errors: np.ndarray, cap_px: float) -> float:
    """Noise scale sigma (px) of 2D reprojection errors: the median of the errors below ``cap_px`` over the
    median of a Rayleigh(1) variable (sqrt(2 ln 2)); NaN when no error is below the cap."""
    e = errors[errors < cap_px]
    if e.size == 0:
        return float("nan")
    return float(np.median(e) / np.sqrt(2.0 * np.log(2.0)))


def cauchy_weights(errors: np.ndarray, sigma: float) -> np.ndarray:
    """IRLS weights of the Cauchy loss with scale ``CAUCHY_C * sigma``, zero beyond ``CUT_SCALES`` scales."""
    c = CAUCHY_C * sigma
    w = 1.0 / (1.0 + np.square(errors / c))
    return np.where(errors < CUT_SCALES * c, w, 0.0)
