"""Ultra-dense 2D-3D correspondences (paper Sec. 3.1, Eq. 1-3).

For each usable mask pixel p with front point q_f and back point q_b, the pixel's 3D points are the back point,
``n`` interior points and the front point::

    d_bar = mean nearest-neighbour distance over all predicted front and back points
    n     = min(floor(|q_f - q_b| / d_bar), MAX_INTERIOR)
    a     = k / (n + 1), k = 0 .. n + 1;   point_k = q_f a + q_b (1 - a)

so k = 0 is q_b, k = n + 1 is q_f and k = 1..n are the paper's interior points. All of them share the pixel's
2D point. ``MAX_INTERIOR`` (128) caps n: beyond it the spacing of a along the segment is under 1 % and more
points only cost memory (with coarsely quantised predictions many points coincide, d_bar tends to 0 and n would
be unbounded). The points are kept implicit (endpoints + n): a point is computed only when a hypothesis samples
it; :meth:`DenseCorrespondences.materialise` lists them all.

Strategies (the ablation, one interface): ``f`` uses only front points, ``b`` only back points, ``bf`` front
and back (each pixel offers its two points), ``bfu`` front, back and the interior points (the full method).
A pixel is usable when the coordinates its strategy needs are finite (f: front, b: back, bf/bfu: both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

STRATEGIES = ("f", "b", "bf", "bfu")


#: Cap on the number of interior points per pixel (see the module docstring).
MAX_INTERIOR = 128


#: d_bar is estimated from at most this many query points (all points are in the tree); the mean over a
#: random subset of 512 has a relative standard error of about 3 %, and n only sets the spacing of a (more
#: queries cost time and change little; benchmarks/RESULTS.md).
DBAR_QUERIES = 512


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


def as_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(0 if rng is None else rng)


@numba.njit(cache=True, nogil=True)
def _widest_axis(points) -> int:
    """The coordinate axis along which the points (N, 3) spread the most."""
    axis, widest = 0, -1.0
    for a in range(3):
        lo, hi = points[0, a], points[0, a]
        for i in range(points.shape[0]):
            lo, hi = min(lo, points[i, a]), max(hi, points[i, a])
        if hi - lo > widest:
            axis, widest = a, hi - lo
    return axis


@numba.njit(cache=True, nogil=True)
def _nn_distances(points, axis, order, queries, out):
    """Distance from each point ``points[queries[q]]`` to its nearest other point of ``points`` (N, 3), exact:
    with ``order`` the points' order along ``axis``, a sweep runs from each query's place in that order outwards
    both ways, each stopping once the gap along the axis alone reaches the best distance so far."""
    n = points.shape[0]
    pts = np.empty((n, 3))
    position = np.empty(n, np.int64)
    for r in range(n):
        i = order[r]
        position[i] = r
        pts[r, 0], pts[r, 1], pts[r, 2] = points[i, axis], points[i, (axis + 1) % 3], points[i, (axis + 2) % 3]
    for q in range(queries.shape[0]):
        i = position[queries[q]]
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        best = np.inf
        for step in (1, -1):
            j = i + step
            while 0 <= j < n:
                dx = pts[j, 0] - x
                if dx * dx >= best:
                    break
                dy, dz = pts[j, 1] - y, pts[j, 2] - z
                best = min(best, dx * dx + dy * dy + dz * dz)
                j += step
        out[q] = np.sqrt(best)


def mean_nn_distance(points: np.ndarray, max_queries: int | None = DBAR_QUERIES, rng=None) -> float:
    """Mean distance from each point to its nearest other point (exact nearest neighbours, :func:`_nn_distances`:
    on a crop's predicted surfaces several times quicker than building a k-d tree).

    With ``max_queries`` set and more points than that, the mean is taken over a random subset of query points
    (their neighbours are sought among all points)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    n = points.shape[0]
    if n < 2:
        return float("nan")
    queries = np.arange(n)
    if max_queries is not None and n > max_queries:
        queries = as_rng(rng).choice(n, max_queries, replace=False)
    axis = _widest_axis(points)
    dist = np.empty(len(queries))
    _nn_distances(points, axis, np.argsort(points[:, axis]), queries, dist)
    return float(dist.mean())


def _finite_rows(a: np.ndarray) -> np.ndarray:
    """(N,) True where every entry of row i of a (N, C) is finite (a NaN or inf makes the row's sum NaN or inf;
    no coordinate is near 1e308, where a sum of finite values would overflow)."""
    return np.isfinite(a @ np.ones(a.shape[1]))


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
    front = np.take(np.asarray(front_xyz, dtype=np.float64).reshape(-1, 3), flat, axis=0)
    back = np.take(np.asarray(back_xyz, dtype=np.float64).reshape(-1, 3), flat, axis=0)
    uv = np.take(np.asarray(pixel_uv, dtype=np.float64).reshape(-1, 2), flat, axis=0)
    ok = _finite_rows(uv)
    if strategy in ("f", "bf", "bfu"):
        ok &= _finite_rows(front)
    if strategy in ("b", "bf", "bfu"):
        ok &= _finite_rows(back)
    if not ok.all():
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
