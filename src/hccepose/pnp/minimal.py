"""The minimal solver: P3P on three points of a minimal set, the fourth picking among the up to four solutions.

By default our numba Grunert solver (quartic by Ferrari, Newton-polished; all hypotheses in one call), or
OpenCV's AP3P (``solver="ap3p"``, one call per hypothesis, several times slower in Python).
"""

from __future__ import annotations

import cv2
import numba
import numpy as np

from hccepose.pnp.hypotheses import Hypotheses, degenerate

#: The minimal solvers :func:`solve_minimal` offers.
MINIMAL_SOLVERS = ("grunert", "ap3p")


@numba.njit(cache=True, nogil=True)
def _frame(p0, p1, p2, F) -> None:
    """Orthonormal frame (columns of F) of a triangle: edge p0->p1, in-plane normal, plane normal."""
    e0, e1, e2 = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    ln = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    e0, e1, e2 = e0 / ln, e1 / ln, e2 / ln
    g0, g1, g2 = p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]
    n0, n1, n2 = e1 * g2 - e2 * g1, e2 * g0 - e0 * g2, e0 * g1 - e1 * g0
    ln = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    n0, n1, n2 = n0 / ln, n1 / ln, n2 / ln
    F[0, 0], F[1, 0], F[2, 0] = e0, e1, e2
    F[0, 1], F[1, 1], F[2, 1] = n1 * e2 - n2 * e1, n2 * e0 - n0 * e2, n0 * e1 - n1 * e0
    F[0, 2], F[1, 2], F[2, 2] = n0, n1, n2


@numba.njit(cache=True, nogil=True)
def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@numba.njit(cache=True, nogil=True)
def _dist2(a, b) -> float:
    d0, d1, d2 = a[0] - b[0], a[1] - b[1], a[2] - b[2]
    return d0 * d0 + d1 * d1 + d2 * d2


@numba.njit(cache=True, nogil=True)
def _cubic_max_root(B: float, C: float, D: float) -> float:
    """Largest real root of m^3 + B m^2 + C m + D (Cardano / trigonometric form, one Newton polish)."""
    P = C - B * B / 3.0
    Q = 2.0 * B * B * B / 27.0 - B * C / 3.0 + D
    disc = Q * Q / 4.0 + P * P * P / 27.0
    if disc >= 0.0:
        sq = np.sqrt(disc)
        z = np.cbrt(-Q / 2.0 + sq) + np.cbrt(-Q / 2.0 - sq)
    else:
        arg = min(1.0, max(-1.0, 3.0 * Q / (2.0 * P) * np.sqrt(-3.0 / P)))
        z = 2.0 * np.sqrt(-P / 3.0) * np.cos(np.arccos(arg) / 3.0)
    m = z - B / 3.0
    der = (3.0 * m + 2.0 * B) * m + C
    if der != 0.0:
        m -= (((m + B) * m + C) * m + D) / der
    return m


@numba.njit(cache=True, nogil=True)
def _quartic_real_roots(A4: float, A3: float, A2: float, A1: float, A0: float, out: np.ndarray) -> int:
    """Real roots of A4 x^4 + ... + A0 (Ferrari, near-double roots kept) into out; returns their number."""
    a, b, c, d = A3 / A4, A2 / A4, A1 / A4, A0 / A4
    p = b - 3.0 * a * a / 8.0
    q = c - a * b / 2.0 + a * a * a / 8.0
    r = d - a * c / 4.0 + a * a * b / 16.0 - 3.0 * a * a * a * a / 256.0
    n = 0
    m = _cubic_max_root(p, p * p / 4.0 - r, -q * q / 8.0)
    tol = 1e-10 * (1.0 + abs(p) + abs(r))
    if m > tol:
        w = np.sqrt(2.0 * m)
        for sgn in (-1.0, 1.0):
            # y^2 + sgn w y + (p/2 + m - sgn q / (2 w)) = 0
            c0 = p / 2.0 + m - sgn * q / (2.0 * w)
            disc = w * w - 4.0 * c0
            if disc < -tol:
                continue
            sq = np.sqrt(max(disc, 0.0))
            out[n], out[n + 1] = (-sgn * w + sq) / 2.0, (-sgn * w - sq) / 2.0
            n += 2
    else:  # q ~ 0: biquadratic y^4 + p y^2 + r
        disc = p * p - 4.0 * r
        if disc >= -tol:
            sq = np.sqrt(max(disc, 0.0))
            for y2 in ((-p + sq) / 2.0, (-p - sq) / 2.0):
                if y2 >= -tol:
                    y = np.sqrt(max(y2, 0.0))
                    out[n], out[n + 1] = y, -y
                    n += 2
    for i in range(n):
        x = out[i] - a / 4.0
        for _ in range(2):  # polish on the original quartic
            val = (((A4 * x + A3) * x + A2) * x + A1) * x + A0
            der = ((4.0 * A4 * x + 3.0 * A3) * x + 2.0 * A2) * x + A1
            if der == 0.0:
                break
            x -= val / der
        out[i] = x
    return n


@numba.njit(cache=True, nogil=True)
def _grunert_p3p(obj, img, K, Kinv, R_out, t_out, ok_out):
    """P3P (Grunert's quartic) on points 0-2 of each minimal set, the solution that best reprojects point 3.

    Depths s_i along unit bearings f_i with s2 = u s1, s3 = v s1; v solves a quartic (coefficients as in
    Haralick et al. 1994), real roots by Ferrari's method, polished by Newton steps. R from the two
    triangles' orthonormal frames (exact: a P3P solution preserves the triangle), t = C_1 - R P_1. The depths
    get two Newton steps on the distance equations first."""
    f = np.empty((4, 3))
    roots = np.empty(4)
    J = np.zeros((3, 3))
    Fw, Fc, C, R, t = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    for h in range(obj.shape[0]):
        ok_out[h] = False
        for i in range(4):
            for r in range(3):
                f[i, r] = Kinv[r, 0] * img[h, i, 0] + Kinv[r, 1] * img[h, i, 1] + Kinv[r, 2]
            ln = np.sqrt(_dot(f[i], f[i]))
            f[i, 0], f[i, 1], f[i, 2] = f[i, 0] / ln, f[i, 1] / ln, f[i, 2] / ln
        P1, P2, P3 = obj[h, 0], obj[h, 1], obj[h, 2]
        a2 = _dist2(P2, P3)
        b2 = _dist2(P1, P3)
        c2 = _dist2(P1, P2)
        if b2 <= 0.0:
            continue
        ca, cb, cg = _dot(f[1], f[2]), _dot(f[0], f[2]), _dot(f[0], f[1])
        q = (a2 - c2) / b2
        p = (a2 + c2) / b2
        A4 = (q - 1) ** 2 - 4 * c2 / b2 * ca * ca
        A3 = 4 * (q * (1 - q) * cb - (1 - p) * ca * cg + 2 * c2 / b2 * ca * ca * cb)
        A2 = 2 * (
            q * q
            - 1
            + 2 * q * q * cb * cb
            + 2 * (b2 - c2) / b2 * ca * ca
            - 4 * p * ca * cb * cg
            + 2 * (b2 - a2) / b2 * cg * cg
        )
        A1 = 4 * (-q * (1 + q) * cb + 2 * a2 / b2 * cg * cg * cb - (1 - p) * ca * cg)
        A0 = (1 + q) ** 2 - 4 * a2 / b2 * cg * cg
        scale = max(abs(A4), abs(A3), abs(A2), abs(A1), abs(A0))
        if not (abs(A4) > 1e-10 * scale):
            continue
        nroots = _quartic_real_roots(A4, A3, A2, A1, A0, roots)
        _frame(P1, P2, P3, Fw)
        best = np.inf
        for ri in range(nroots):
            v = roots[ri]
            den = 2.0 * (cg - v * ca)
            s1sq = b2 / (1.0 + v * v - 2.0 * v * cb)
            if v <= 0.0 or den == 0.0 or not (s1sq > 0.0):
                continue
            u = ((q - 1.0) * v * v - 2.0 * q * cb * v + 1.0 + q) / den
            if u <= 0.0:
                continue
            s1 = np.sqrt(s1sq)
            s2, s3 = u * s1, v * s1
            for _ in range(2):  # Newton on the three law-of-cosines equations (u is ill-conditioned at times)
                r12 = s1 * s1 + s2 * s2 - 2.0 * s1 * s2 * cg - c2
                r13 = s1 * s1 + s3 * s3 - 2.0 * s1 * s3 * cb - b2
                r23 = s2 * s2 + s3 * s3 - 2.0 * s2 * s3 * ca - a2
                J[0, 0], J[0, 1], J[0, 2] = 2.0 * (s1 - s2 * cg), 2.0 * (s2 - s1 * cg), 0.0
                J[1, 0], J[1, 1], J[1, 2] = 2.0 * (s1 - s3 * cb), 0.0, 2.0 * (s3 - s1 * cb)
                J[2, 0], J[2, 1], J[2, 2] = 0.0, 2.0 * (s2 - s3 * ca), 2.0 * (s3 - s2 * ca)
                # Cramer's rule on the sparse 3x3 system J step = r
                j00, j01, j10, j12, j21, j22 = J[0, 0], J[0, 1], J[1, 0], J[1, 2], J[2, 1], J[2, 2]
                det = j00 * (-j12 * j21) - j01 * (j10 * j22)
                if not (abs(det) > 1e-12 * (s1 * s2 * s3)):
                    break
                d1 = r12 * (-j12 * j21) - j01 * (r13 * j22 - j12 * r23)
                d2 = j00 * (r13 * j22 - j12 * r23) - r12 * (j10 * j22)
                d3 = j00 * (j21 * -r13) - j01 * (j10 * r23) + r12 * (j10 * j21)
                s1, s2, s3 = s1 - d1 / det, s2 - d2 / det, s3 - d3 / det
            for r in range(3):  # the camera points C_i = s_i f_i
                C[0, r], C[1, r], C[2, r] = s1 * f[0, r], s2 * f[1, r], s3 * f[2, r]
            _frame(C[0], C[1], C[2], Fc)
            for r in range(3):  # R = Fc Fw^T, t = C_1 - R P_1
                for c in range(3):
                    R[r, c] = Fc[r, 0] * Fw[c, 0] + Fc[r, 1] * Fw[c, 1] + Fc[r, 2] * Fw[c, 2]
                t[r] = C[0, r] - _dot(R[r], P1)
            P4 = obj[h, 3]
            X0, X1, X2 = _dot(R[0], P4) + t[0], _dot(R[1], P4) + t[1], _dot(R[2], P4) + t[2]
            if not X2 > 0.0:
                continue
            du = (K[0, 0] * X0 + K[0, 1] * X1) / X2 + K[0, 2] - img[h, 3, 0]
            dv = K[1, 1] * X1 / X2 + K[1, 2] - img[h, 3, 1]
            err = du * du + dv * dv
            if err < best and np.all(np.isfinite(R)) and np.all(np.isfinite(t)):
                best = err
                R_out[h], t_out[h] = R, t
                ok_out[h] = True


def solve_minimal(hyp: Hypotheses, K: np.ndarray, solver: str = "grunert", with_index: bool = False):
    """Solve every non-degenerate minimal set -> (R (V, 3, 3), t (V, 3)) of the valid ones, in sampling order;
    with ``with_index`` also (V,) the number of each valid one's minimal set in ``hyp``.

    ``solver``: "grunert" (numba P3P above, the default) or "ap3p" (OpenCV's SOLVEPNP_AP3P, one call each)."""
    keep = np.flatnonzero(~degenerate(hyp.object_points, hyp.image_points))
    obj, img = hyp.object_points[keep], hyp.image_points[keep]
    if solver == "grunert":
        R = np.empty((len(keep), 3, 3))
        t = np.empty((len(keep), 3))
        ok = np.zeros(len(keep), np.bool_)
        if len(keep):
            _grunert_p3p(obj, img, K, np.linalg.inv(K), R, t, ok)
        return (R[ok], t[ok], keep[ok]) if with_index else (R[ok], t[ok])
    if solver != "ap3p":
        raise ValueError(f"minimal_solver must be one of {MINIMAL_SOLVERS}, got {solver!r}")
    Rs, ts, index = [], [], []
    for j, o, i in zip(keep, obj, img):
        try:
            ok, rvec, tvec = cv2.solvePnP(o, i, K, None, flags=cv2.SOLVEPNP_AP3P)
        except cv2.error:
            continue
        if ok and np.isfinite(rvec).all() and np.isfinite(tvec).all():
            Rs.append(cv2.Rodrigues(rvec)[0])
            ts.append(tvec.ravel())
            index.append(j)
    if not Rs:
        Rs, ts = np.zeros((0, 3, 3)), np.zeros((0, 3))
    Rs, ts = np.array(Rs).reshape(-1, 3, 3), np.array(ts).reshape(-1, 3)
    return (Rs, ts, np.array(index, np.int64)) if with_index else (Rs, ts)
