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
def _normal_equations(R, t, K, xyz, uv):
    """J^T J (6, 6), J^T r (6,) and the squared-error sum for the update x_cam <- exp([w]) x_cam + dt."""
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
        cost += ru * ru + rv * rv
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
            Jtr[a] += J[0, a] * ru + J[1, a] * rv
            for b in range(a, 6):
                JtJ[a, b] += J[0, a] * J[0, b] + J[1, a] * J[1, b]
    for a in range(6):
        for b in range(a):
            JtJ[a, b] = JtJ[b, a]
    return JtJ, Jtr, cost


@numba.njit(cache=True, nogil=True)
def _object_space_normal_equations(R, t, rays, xyz):
    """As :func:`_normal_equations` for the object-space error: r = (I - v v^T)(R X + t), the part of the camera
    point orthogonal to its pixel's unit ray v (mm)."""
    JtJ = np.zeros((6, 6))
    Jtr = np.zeros(6)
    cost = 0.0
    M = np.zeros((3, 6))
    J = np.zeros((3, 6))
    r = np.zeros(3)
    Xc = np.zeros(3)
    M[0, 3], M[1, 4], M[2, 5] = 1.0, 1.0, 1.0
    for i in range(xyz.shape[0]):
        for a in range(3):
            Xc[a] = R[a, 0] * xyz[i, 0] + R[a, 1] * xyz[i, 1] + R[a, 2] * xyz[i, 2] + t[a]
        along = rays[i, 0] * Xc[0] + rays[i, 1] * Xc[1] + rays[i, 2] * Xc[2]
        for a in range(3):
            r[a] = Xc[a] - along * rays[i, a]
        cost += r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
        # d(Xc)/d(w, dt) = [-[Xc]x | I]; J = (I - v v^T) of it
        M[0, 1], M[0, 2], M[1, 0], M[1, 2], M[2, 0], M[2, 1] = Xc[2], -Xc[1], -Xc[2], Xc[0], Xc[1], -Xc[0]
        for b in range(6):
            vm = rays[i, 0] * M[0, b] + rays[i, 1] * M[1, b] + rays[i, 2] * M[2, b]
            for a in range(3):
                J[a, b] = M[a, b] - rays[i, a] * vm
        for a in range(6):
            Jtr[a] += J[0, a] * r[0] + J[1, a] * r[1] + J[2, a] * r[2]
            for b in range(a, 6):
                JtJ[a, b] += J[0, a] * J[0, b] + J[1, a] * J[1, b] + J[2, a] * J[2, b]
    for a in range(6):
        for b in range(a):
            JtJ[a, b] = JtJ[b, a]
    return JtJ, Jtr, cost


def pixel_rays(K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, 3) unit viewing rays of image points (N, 2) in the camera frame."""
    rays = np.c_[uv, np.ones(len(uv))] @ np.linalg.inv(K).T
    return np.ascontiguousarray(rays / np.linalg.norm(rays, axis=1, keepdims=True))


def refine_pose(
    R: np.ndarray, t: np.ndarray, K: np.ndarray, xyz: np.ndarray, uv: np.ndarray, iterations: int = 10,
    error: str = "object",
) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on the squared error of the given correspondences.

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
    if error == "object":
        rays = pixel_rays(K, uv)

        def normal_equations(R, t):
            return _object_space_normal_equations(R, t, rays, xyz)
    else:
        def normal_equations(R, t):
            return _normal_equations(R, t, K, xyz, uv)
    JtJ, Jtr, cost = normal_equations(R, t)
    lam = 1e-3
    for _ in range(iterations):
        A = JtJ + lam * np.diag(np.diag(JtJ) + 1e-12)
        try:
            step = -np.linalg.solve(A, Jtr)
        except np.linalg.LinAlgError:
            break
        dR = _rodrigues(step[0], step[1], step[2])
        R_new, t_new = dR @ R, dR @ t + step[3:]
        JtJ_n, Jtr_n, cost_n = normal_equations(R_new, t_new)
        if cost_n <= cost:
            converged = cost - cost_n <= 1e-12 * max(cost, 1e-300) or np.abs(step).max() < 1e-12
            R, t, JtJ, Jtr, cost = R_new, t_new, JtJ_n, Jtr_n, cost_n
            lam = max(lam / 10.0, 1e-9)
            if converged:
                break
        else:
            lam *= 10.0
            if lam > 1e6:
                break
    # re-orthonormalise (products of rotations drift by rounding only)
    u, _, vt = np.linalg.svd(R)
    return u @ vt, t
