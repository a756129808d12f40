"""Ultra-dense 2D-3D correspondences and the constrained RANSAC-PnP (HccePose(BF), paper Sec. 3.1).

Inputs are a crop mask, the predicted front- and back-surface object coordinates of every crop pixel (mm,
object frame), the image point (u, v) of every crop pixel in the full image (``geometry.crop_pixel_grid``) and
the full-image intrinsics K.

Correspondences (:func:`dense_correspondences`). For each usable mask pixel p with front point q_f and back
point q_b, the pixel's 3D points are the back point, ``n`` interior points and the front point::

    d_bar = mean nearest-neighbour distance over all predicted front and back points (cKDTree, k=2)
    n     = min(floor(|q_f - q_b| / d_bar), MAX_INTERIOR)
    a     = k / (n + 1), k = 0 .. n + 1;   point_k = q_f a + q_b (1 - a)

so k = 0 is q_b, k = n + 1 is q_f and k = 1..n are the paper's interior points (Eq. 1-3). All of them share
the pixel's 2D point. ``MAX_INTERIOR`` (128) caps n: beyond it the spacing of a along the segment is under
1 % and more points only cost memory (with coarsely quantised predictions many points coincide, d_bar
tends to 0 and n would be unbounded). The points are kept implicit (endpoints + n): a point is computed only
when a hypothesis samples it; :meth:`DenseCorrespondences.materialise` lists them all.

Strategies (the ablation, one interface): ``f`` uses only front points, ``b`` only back points, ``bf`` front
and back (each pixel offers its two points), ``bfu`` front, back and the interior points (the full method).
A pixel is usable when the coordinates its strategy needs are finite (f: front, b: back, bf/bfu: both).

RANSAC (:func:`sample_hypotheses`, :func:`solve_pose`). Each hypothesis draws ``MIN_SET`` (4) DISTINCT pixels,
uniformly, and for each drawn pixel ONE of its points, uniformly over k = 0..n+1, so no hypothesis holds two
points of one pixel. Each minimal set is solved by P3P on three points, the fourth picking among the up to
four solutions: by default our numba Grunert solver (quartic by Ferrari, Newton-polished; all hypotheses in one
call), or OpenCV's AP3P (``minimal_solver="ap3p"``, one call per hypothesis, several times slower in Python).
Samples whose three solving points are collinear/coincident in 3D or in the image are skipped. All hypotheses
are scored at once (numba kernel over hypotheses x points) by counting the scored points (f: front, b: back,
bf/bfu: front and back) whose reprojection error is below ``threshold_px``. The best hypothesis is refined by
Levenberg-Marquardt on its inliers (two rounds: refine, re-select inliers, refine), and the result reports the
inlier count of the final pose and confidence = inliers / scored points. The refinement minimises by default
the object-space error (each point's distance from its pixel's ray), which is unbiased when the errors are in
the predicted 3D points; the reprojection error places a noisy prediction too far (:func:`refine_pose`).

Never raises on bad *data* (fewer than 4 usable pixels, NaN coordinates, degenerate samples): it returns
``PnPResult(success=False, reason=...)``. Bad *arguments* (shapes, unknown strategy) raise ValueError.
Deterministic for a given seed/Generator (``rng=None`` means seed 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numba
import numpy as np
from scipy.spatial import cKDTree

STRATEGIES = ("f", "b", "bf", "bfu")
#: What the final Levenberg-Marquardt minimises (see :func:`refine_pose`).
REFINE_ERRORS = ("object", "image")
#: Cap on the number of interior points per pixel (see the module docstring).
MAX_INTERIOR = 128
#: Pixels per minimal set (P3P: three to solve, one to choose among the solutions).
MIN_SET = 4
#: d_bar is estimated from at most this many query points (all points are in the tree); the mean over a
#: random subset of 1024 has a relative standard error of about 2 %, and n only sets the spacing of a.
DBAR_QUERIES = 1024
#: A minimal sample is degenerate when the sine of the smallest angle of its solving triangle (3D or image)
#: is below this.
_DEGENERATE_SIN = 1e-3


@dataclass(frozen=True, eq=False)
class DenseCorrespondences:
    """The usable pixels of a crop with their point sets, kept implicit.

    Pixel row r owns ``n_points[r]`` 3D points ``first[r] (1 - a) + last[r] a``, a = k / (n_points[r] - 1),
    k = 0..n_points[r]-1 (a = 1 when it owns one point). For bf/bfu ``first`` is the back point and ``last``
    the front point; for f (b) both are the front (back) point.
    """

    strategy: str
    pixel_index: np.ndarray  # (N,) flat index into the (H, W) mask
    uv: np.ndarray  # (N, 2) image points
    first: np.ndarray  # (N, 3)
    last: np.ndarray  # (N, 3)
    n_points: np.ndarray  # (N,) int64 >= 1
    d_bar: float  # mean NN distance (nan unless bfu)
    score_xyz: np.ndarray  # (M, 3) points used to score hypotheses
    score_uv: np.ndarray  # (M, 2) their image points

    @property
    def n_pixels(self) -> int:
        return int(self.pixel_index.shape[0])

    @property
    def n_correspondences(self) -> int:
        """Total number of 2D-3D correspondences (all points of all pixels)."""
        return int(self.n_points.sum())

    def points(self, rows: np.ndarray, k: np.ndarray) -> np.ndarray:
        """3D point number k of pixel row ``rows`` (broadcast arrays of ints) -> (..., 3)."""
        rows = np.asarray(rows)
        k = np.asarray(k)
        denom = np.maximum(self.n_points[rows] - 1, 1)
        a = np.where(self.n_points[rows] > 1, k / denom, 1.0)[..., None]
        return self.first[rows] * (1.0 - a) + self.last[rows] * a

    def materialise(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All correspondences: (points (C, 3), image points (C, 2), pixel row of each (C,))."""
        rows = np.repeat(np.arange(self.n_pixels), self.n_points)
        starts = np.cumsum(self.n_points) - self.n_points
        k = np.arange(rows.shape[0]) - np.repeat(starts, self.n_points)
        return self.points(rows, k), self.uv[rows], rows


@dataclass(frozen=True, eq=False)
class Hypotheses:
    """Minimal sets: ``rows`` (H, m) pixel rows of the correspondences, ``k`` (H, m) which point of each pixel,
    ``pixel_index`` (H, m) flat mask index, ``object_points`` (H, m, 3), ``image_points`` (H, m, 2)."""

    rows: np.ndarray
    k: np.ndarray
    pixel_index: np.ndarray
    object_points: np.ndarray
    image_points: np.ndarray


@dataclass(eq=False)
class PnPResult:
    """Outcome of :func:`solve_pose`. R, t are NaN when ``success`` is False; ``reason`` says why.

    ``inliers``: scored points within the threshold at the final pose; ``confidence`` = inliers / n_scored;
    ``inlier_mask`` (n_scored,) over the scored points (bf/bfu: the n_pixels front points, then the back
    points); ``hypothesis_inliers``: the best hypothesis's count before refinement; ``valid_hypotheses``:
    minimal sets that gave a pose; ``n_correspondences``: all 2D-3D correspondences (interior included)."""

    success: bool
    R: np.ndarray
    t: np.ndarray
    inliers: int
    confidence: float
    reason: str = ""
    strategy: str = "bfu"
    n_pixels: int = 0
    n_correspondences: int = 0
    n_scored: int = 0
    d_bar: float = float("nan")
    valid_hypotheses: int = 0
    hypothesis_inliers: int = 0
    inlier_mask: np.ndarray | None = field(default=None, repr=False)


def _fail(reason: str, strategy: str, **kw) -> PnPResult:
    nan = np.full((3, 3), np.nan)
    return PnPResult(False, nan, np.full(3, np.nan), 0, 0.0, reason, strategy, **kw)


def _as_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(0 if rng is None else rng)


def _check_inputs(mask, front_xyz, back_xyz, pixel_uv, K) -> tuple[np.ndarray, ...]:
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W), got shape {mask.shape}")
    hw = mask.shape
    arrays = []
    for name, arr, c in (("front_xyz", front_xyz, 3), ("back_xyz", back_xyz, 3), ("pixel_uv", pixel_uv, 2)):
        arr = np.asarray(arr, dtype=np.float64)
        if arr.shape != (*hw, c):
            raise ValueError(f"{name} must have shape {(*hw, c)} to match mask, got {arr.shape}")
        arrays.append(arr)
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] == 0 or K[1, 1] == 0:
        raise ValueError(f"K must be a finite (3, 3) intrinsic matrix, got {K!r}")
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ValueError(f"K must be upper triangular with last row [0, 0, 1], got {K.tolist()}")
    return (mask.astype(bool), *arrays, K)


def mean_nn_distance(points: np.ndarray, max_queries: int | None = DBAR_QUERIES, rng=None) -> float:
    """Mean distance from each point to its nearest other point (cKDTree, k=2).

    With ``max_queries`` set and more points than that, the mean is taken over a random subset of query points
    (the tree holds all points)."""
    points = np.asarray(points, dtype=np.float64)
    if points.shape[0] < 2:
        return float("nan")
    tree = cKDTree(points, leafsize=32, balanced_tree=False, compact_nodes=False)  # quicker to build
    queries = points
    if max_queries is not None and points.shape[0] > max_queries:
        queries = points[_as_rng(rng).choice(points.shape[0], max_queries, replace=False)]
    dist, _ = tree.query(queries, k=2)
    return float(dist[:, 1].mean())


def dense_correspondences(
    mask: np.ndarray,
    front_xyz: np.ndarray,
    back_xyz: np.ndarray,
    pixel_uv: np.ndarray,
    strategy: str = "bfu",
    max_interior: int = MAX_INTERIOR,
    dbar_queries: int | None = DBAR_QUERIES,
    rng=None,
) -> DenseCorrespondences:
    """Per-pixel point sets of the usable mask pixels for ``strategy`` (see the module docstring)."""
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    mask = np.asarray(mask, dtype=bool)
    flat = np.flatnonzero(mask)
    front = np.asarray(front_xyz, dtype=np.float64).reshape(-1, 3)[flat]
    back = np.asarray(back_xyz, dtype=np.float64).reshape(-1, 3)[flat]
    uv = np.asarray(pixel_uv, dtype=np.float64).reshape(-1, 2)[flat]
    ok = np.all(np.isfinite(uv), axis=1)
    if strategy in ("f", "bf", "bfu"):
        ok &= np.all(np.isfinite(front), axis=1)
    if strategy in ("b", "bf", "bfu"):
        ok &= np.all(np.isfinite(back), axis=1)
    flat, front, back, uv = flat[ok], front[ok], back[ok], uv[ok]
    n = flat.shape[0]
    d_bar = float("nan")
    if strategy == "f":
        first, last, n_points = front, front, np.ones(n, np.int64)
        score_xyz, score_uv = front, uv
    elif strategy == "b":
        first, last, n_points = back, back, np.ones(n, np.int64)
        score_xyz, score_uv = back, uv
    else:
        first, last = back, front
        score_xyz = np.concatenate([front, back])
        score_uv = np.concatenate([uv, uv])
        n_points = np.full(n, 2, np.int64)
        if strategy == "bfu" and n > 0:
            d_bar = mean_nn_distance(score_xyz, dbar_queries, rng)
            length = np.linalg.norm(front - back, axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(length > 0, length / d_bar, 0.0)
            ratio = np.where(np.isfinite(ratio), ratio, max_interior)  # d_bar == 0: all points coincide
            n_points += np.minimum(np.floor(ratio), max_interior).astype(np.int64)
    return DenseCorrespondences(strategy, flat, uv, first, last, n_points, d_bar, score_xyz, score_uv)


def _distinct_rows(n: int, iterations: int, m: int, rng: np.random.Generator) -> np.ndarray:
    """(iterations, m) row indices in [0, n), distinct within each row."""
    if n <= 64:
        return np.argsort(rng.random((iterations, n)), axis=1)[:, :m]
    rows = rng.integers(0, n, size=(iterations, m))
    while True:
        s = np.sort(rows, axis=1)
        bad = np.any(s[:, 1:] == s[:, :-1], axis=1)
        if not bad.any():
            return rows
        rows[bad] = rng.integers(0, n, size=(int(bad.sum()), m))


def sample_hypotheses(
    corr: DenseCorrespondences, iterations: int = 150, rng=None, set_size: int = MIN_SET
) -> Hypotheses:
    """Draw ``iterations`` minimal sets of ``set_size`` distinct pixels, one point of each (uniform over k)."""
    rng = _as_rng(rng)
    if corr.n_pixels < set_size:
        raise ValueError(f"need at least {set_size} usable pixels to sample, got {corr.n_pixels}")
    rows = _distinct_rows(corr.n_pixels, iterations, set_size, rng)
    k = np.floor(rng.random(rows.shape) * corr.n_points[rows]).astype(np.int64)
    obj = np.ascontiguousarray(corr.points(rows, k))
    return Hypotheses(rows, k, corr.pixel_index[rows], obj, np.ascontiguousarray(corr.uv[rows]))


def _degenerate(obj: np.ndarray, img: np.ndarray) -> np.ndarray:
    """(H,) True where the first three points of a minimal set are (nearly) collinear in 3D or the image."""

    def small_angle(p: np.ndarray) -> np.ndarray:
        e = [p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]]
        ln = np.stack([np.linalg.norm(x, axis=1) for x in e], axis=1)
        if p.shape[2] == 2:
            cross = np.abs(e[0][:, 0] * e[1][:, 1] - e[0][:, 1] * e[1][:, 0])
        else:
            cross = np.linalg.norm(np.cross(e[0], e[1]), axis=1)
        # twice the area over the product of the two longest edges = sine of the smallest angle
        ls = np.sort(ln, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = cross / (ls[:, 1] * ls[:, 2])
        return ~(s >= _DEGENERATE_SIN)

    return small_angle(obj[:, :3]) | small_angle(img[:, :3])


@numba.njit(cache=True, nogil=True)
def _frame(p0, p1, p2) -> np.ndarray:
    """Orthonormal frame (columns) of a triangle: edge p0->p1, in-plane normal, plane normal."""
    e1 = p1 - p0
    e1 = e1 / np.sqrt(np.sum(e1 * e1))
    n = np.cross(e1, p2 - p0)
    n = n / np.sqrt(np.sum(n * n))
    F = np.empty((3, 3))
    F[:, 0], F[:, 1], F[:, 2] = e1, np.cross(n, e1), n
    return F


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
    for h in range(obj.shape[0]):
        ok_out[h] = False
        for i in range(4):
            for r in range(3):
                f[i, r] = Kinv[r, 0] * img[h, i, 0] + Kinv[r, 1] * img[h, i, 1] + Kinv[r, 2]
            f[i] /= np.sqrt(np.sum(f[i] * f[i]))
        P1, P2, P3 = obj[h, 0], obj[h, 1], obj[h, 2]
        a2 = np.sum((P2 - P3) ** 2)
        b2 = np.sum((P1 - P3) ** 2)
        c2 = np.sum((P1 - P2) ** 2)
        if b2 <= 0.0:
            continue
        ca, cb, cg = np.sum(f[1] * f[2]), np.sum(f[0] * f[2]), np.sum(f[0] * f[1])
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
        Fw = _frame(P1, P2, P3)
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
            C1, C2, C3 = s1 * f[0], s2 * f[1], s3 * f[2]
            R = _frame(C1, C2, C3) @ Fw.T
            t = C1 - R @ P1
            X = R @ obj[h, 3] + t
            if X[2] <= 0.0:
                continue
            du = (K[0, 0] * X[0] + K[0, 1] * X[1]) / X[2] + K[0, 2] - img[h, 3, 0]
            dv = K[1, 1] * X[1] / X[2] + K[1, 2] - img[h, 3, 1]
            err = du * du + dv * dv
            if err < best and np.all(np.isfinite(R)) and np.all(np.isfinite(t)):
                best = err
                R_out[h], t_out[h] = R, t
                ok_out[h] = True


def _solve_minimal(hyp: Hypotheses, K: np.ndarray, solver: str = "grunert") -> tuple[np.ndarray, np.ndarray]:
    """Solve every non-degenerate minimal set -> (R (V, 3, 3), t (V, 3)) of the valid ones.

    ``solver``: "grunert" (numba P3P above, the default) or "ap3p" (OpenCV's SOLVEPNP_AP3P, one call each)."""
    keep = np.flatnonzero(~_degenerate(hyp.object_points, hyp.image_points))
    obj, img = hyp.object_points[keep], hyp.image_points[keep]
    if solver == "grunert":
        R = np.empty((len(keep), 3, 3))
        t = np.empty((len(keep), 3))
        ok = np.zeros(len(keep), np.bool_)
        if len(keep):
            _grunert_p3p(obj, img, K, np.linalg.inv(K), R, t, ok)
        return R[ok], t[ok]
    if solver != "ap3p":
        raise ValueError(f"minimal_solver must be 'grunert' or 'ap3p', got {solver!r}")
    Rs, ts = [], []
    for o, i in zip(obj, img):
        try:
            ok, rvec, tvec = cv2.solvePnP(o, i, K, None, flags=cv2.SOLVEPNP_AP3P)
        except cv2.error:
            continue
        if ok and np.isfinite(rvec).all() and np.isfinite(tvec).all():
            Rs.append(cv2.Rodrigues(rvec)[0])
            ts.append(tvec.ravel())
    if not Rs:
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    return np.array(Rs), np.array(ts)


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


@numba.njit(cache=True, nogil=True, fastmath=True)
def _count_inliers(Rs, ts, K, xyz, uv, thr2):
    """Inlier counts (H,) of every hypothesis over all scored points: |proj(x) - uv|^2 < thr2 and z > 0.

    Branch-free inner loop (compares |P x - uv w|^2 < thr2 w^2 instead of dividing), so it vectorises."""
    nh = Rs.shape[0]
    m = xyz.shape[0]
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
            c += (w > 0.0) & (du * du + dv * dv < thr2 * w * w)
        counts[h] = c
    return counts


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


@numba.njit(cache=True, nogil=True)
def _inlier_kernel(R, t, K, xyz, uv, thr2, out):
    P = K @ np.hstack((R, t.reshape(3, 1)))
    for i in range(xyz.shape[0]):
        w = P[2, 0] * xyz[i, 0] + P[2, 1] * xyz[i, 1] + P[2, 2] * xyz[i, 2] + P[2, 3]
        du = P[0, 0] * xyz[i, 0] + P[0, 1] * xyz[i, 1] + P[0, 2] * xyz[i, 2] + P[0, 3] - uv[i, 0] * w
        dv = P[1, 0] * xyz[i, 0] + P[1, 1] * xyz[i, 1] + P[1, 2] * xyz[i, 2] + P[1, 3] - uv[i, 1] * w
        out[i] = (w > 0.0) and (du * du + dv * dv < thr2 * w * w)


def _inlier_mask(R, t, K, xyz, uv, threshold_px: float) -> np.ndarray:
    """(M,) bool: in front of the camera and reprojected within threshold_px (same test as the scoring)."""
    out = np.empty(xyz.shape[0], np.bool_)
    _inlier_kernel(
        np.ascontiguousarray(R, np.float64),
        np.ascontiguousarray(t, np.float64).ravel(),
        K,
        xyz,
        uv,
        float(threshold_px) ** 2,
        out,
    )
    return out


def solve_pose(
    mask: np.ndarray,
    front_xyz: np.ndarray,
    back_xyz: np.ndarray,
    pixel_uv: np.ndarray,
    K: np.ndarray,
    strategy: str = "bfu",
    iterations: int = 150,
    threshold_px: float = 2.0,
    rng=None,
    refine: bool = True,
    minimal_solver: str = "grunert",
    refine_error: str = "object",
) -> PnPResult:
    """Pose (R, t) of the object from predicted front/back coordinates with the constrained RANSAC-PnP.

    ``mask`` (H, W) bool, ``front_xyz``/``back_xyz`` (H, W, 3) object frame mm, ``pixel_uv`` (H, W, 2) image
    point of every crop pixel, ``K`` (3, 3) of the full image. See the module docstring for the method.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    if int(iterations) < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    if minimal_solver not in ("grunert", "ap3p"):
        raise ValueError(f"minimal_solver must be 'grunert' or 'ap3p', got {minimal_solver!r}")
    if refine_error not in REFINE_ERRORS:
        raise ValueError(f"refine_error must be one of {REFINE_ERRORS}, got {refine_error!r}")
    if not (np.isfinite(threshold_px) and threshold_px > 0):
        raise ValueError(f"threshold_px must be a positive number, got {threshold_px}")
    mask, front_xyz, back_xyz, pixel_uv, K = _check_inputs(mask, front_xyz, back_xyz, pixel_uv, K)
    rng = _as_rng(rng)
    corr = dense_correspondences(mask, front_xyz, back_xyz, pixel_uv, strategy, rng=rng)
    info = dict(n_pixels=corr.n_pixels, n_correspondences=corr.n_correspondences, n_scored=corr.score_xyz.shape[0])
    info["d_bar"] = corr.d_bar
    if corr.n_pixels < MIN_SET:
        return _fail(f"fewer than {MIN_SET} usable pixels ({corr.n_pixels})", strategy, **info)
    hyp = sample_hypotheses(corr, int(iterations), rng)
    Rs, ts = _solve_minimal(hyp, K, minimal_solver)
    info["valid_hypotheses"] = int(Rs.shape[0])
    if Rs.shape[0] == 0:
        return _fail(f"all {iterations} minimal samples were degenerate or unsolvable", strategy, **info)
    xyz, uv = np.ascontiguousarray(corr.score_xyz), np.ascontiguousarray(corr.score_uv)
    counts = _count_inliers(Rs, ts, K, xyz, uv, float(threshold_px) ** 2)
    best = int(np.argmax(counts))
    info["hypothesis_inliers"] = int(counts[best])
    if counts[best] < MIN_SET:
        return _fail(f"best hypothesis has only {int(counts[best])} inliers", strategy, **info)
    R, t = Rs[best].copy(), ts[best].copy()
    inl = _inlier_mask(R, t, K, xyz, uv, threshold_px)
    if refine:
        for _ in range(2):
            R_ref, t_ref = refine_pose(R, t, K, xyz[inl], uv[inl], error=refine_error)
            new = _inlier_mask(R_ref, t_ref, K, xyz, uv, threshold_px)
            if new.sum() < MIN_SET or not (np.all(np.isfinite(R_ref)) and np.all(np.isfinite(t_ref))):
                break  # keep the last pose with support
            R, t, inl = R_ref, t_ref, new
    n_in = int(inl.sum())
    if n_in < MIN_SET or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return _fail(f"refined pose has only {n_in} inliers", strategy, **info)
    return PnPResult(True, R, t, n_in, n_in / xyz.shape[0], "", strategy, inlier_mask=inl, **info)
