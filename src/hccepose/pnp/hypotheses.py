"""RANSAC minimal sets that never hold two 3D points of one pixel.

Each hypothesis draws ``MIN_SET`` (4) DISTINCT pixels, uniformly, and for each drawn pixel ONE of its points,
uniformly over k = 0..n+1 (:mod:`hccepose.pnp.correspondences`). Samples whose three solving points are
collinear or coincident in 3D or in the image are degenerate (:func:`degenerate`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from hccepose.pnp.correspondences import DenseCorrespondences, as_rng

#: Pixels per minimal set (P3P: three to solve, one to choose among the solutions).
MIN_SET = 4


#: A minimal sample is degenerate when the sine of the smallest angle of its solving triangle (3D or image)
#: is below this.
_DEGENERATE_SIN = 1e-3


@dataclass(frozen=True, eq=False)
class Hypotheses:
    """Minimal sets: ``rows`` (H, m) pixel rows of the correspondences, ``k`` (H, m) which point of each pixel,
    ``pixel_index`` (H, m) flat mask index, ``object_points`` (H, m, 3), ``image_points`` (H, m, 2)."""

    rows: np.ndarray
    k: np.ndarray
    pixel_index: np.ndarray
    object_points: np.ndarray
    image_points: np.ndarray

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    def batch(self, start: int, stop: int) -> Hypotheses:
        """The minimal sets start..stop-1 (views of these arrays)."""
        return Hypotheses(self.rows[start:stop], self.k[start:stop], self.pixel_index[start:stop],
                          self.object_points[start:stop], self.image_points[start:stop])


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
    rng = as_rng(rng)
    if corr.n_pixels < set_size:
        raise ValueError(f"need at least {set_size} usable pixels to sample, got {corr.n_pixels}")
    rows = _distinct_rows(corr.n_pixels, iterations, set_size, rng)
    k = np.floor(rng.random(rows.shape) * corr.n_points[rows]).astype(np.int64)
    obj = np.ascontiguousarray(corr.points(rows, k))
    return Hypotheses(rows, k, corr.pixel_index[rows], obj, np.ascontiguousarray(corr.uv[rows]))


@numba.njit(cache=True, nogil=True)
def _smallest_angle_sine(p0, p1, p2) -> float:
    """Sine of the smallest angle of the triangle p0 p1 p2 (2D or 3D points): twice its area over the product
    of its two longest edges (0 for a degenerate one, NaN for NaN points)."""
    dim = p0.shape[0]
    e = np.empty((3, 3))
    for d in range(3):
        e[0, d] = p1[d] - p0[d] if d < dim else 0.0
        e[1, d] = p2[d] - p1[d] if d < dim else 0.0
        e[2, d] = p0[d] - p2[d] if d < dim else 0.0
    c0 = e[0, 1] * e[1, 2] - e[0, 2] * e[1, 1]
    c1 = e[0, 2] * e[1, 0] - e[0, 0] * e[1, 2]
    c2 = e[0, 0] * e[1, 1] - e[0, 1] * e[1, 0]
    cross = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    ln = np.empty(3)
    for i in range(3):
        ln[i] = np.sqrt(e[i, 0] * e[i, 0] + e[i, 1] * e[i, 1] + e[i, 2] * e[i, 2])
    ln.sort()
    den = ln[1] * ln[2]
    return cross / den if den > 0.0 else 0.0


@numba.njit(cache=True, nogil=True)
def _degenerate_kernel(obj, img, out):
    for h in range(obj.shape[0]):
        s3 = _smallest_angle_sine(obj[h, 0], obj[h, 1], obj[h, 2])
        s2 = _smallest_angle_sine(img[h, 0], img[h, 1], img[h, 2])
        out[h] = not (s3 >= _DEGENERATE_SIN and s2 >= _DEGENERATE_SIN)


def degenerate(obj: np.ndarray, img: np.ndarray) -> np.ndarray:
    """(H,) True where the first three points of a minimal set are (nearly) collinear in 3D or the image: the
    sine of the smallest angle of their triangle is below ``_DEGENERATE_SIN`` (or NaN)."""
    out = np.empty(obj.shape[0], np.bool_)
    _degenerate_kernel(np.ascontiguousarray(obj, np.float64), np.ascontiguousarray(img, np.float64), out)
    return out
