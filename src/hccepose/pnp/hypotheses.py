"""RANSAC minimal sets that never hold two 3D points of one pixel.

Each hypothesis draws ``MIN_SET`` (4) DISTINCT pixels, uniformly, and for each drawn pixel ONE of its points,
uniformly over k = 0..n+1 (:mod:`hccepose.pnp.correspondences`). Samples whose three solving points are
collinear or coincident in 3D or in the image are degenerate (:func:`degenerate`).
"""

from __future__ import annotations

from dataclasses import dataclass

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


def degenerate(obj: np.ndarray, img: np.ndarray) -> np.ndarray:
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
