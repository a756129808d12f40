"""The PnP's numba kernels against plain references: the exact nearest-neighbour sweep (against scipy's k-d tree),
the degenerate-sample test (against the triangle's smallest angle in numpy) and the 6 x 6 Cholesky solve."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hccepose.pnp import mean_nn_distance
from hccepose.pnp.hypotheses import _DEGENERATE_SIN, degenerate
from hccepose.pnp.refine import _cholesky_solve6


def _tree_mean_nn(points: np.ndarray, queries: np.ndarray | None = None) -> float:
    dist, _ = cKDTree(points).query(points if queries is None else points[queries], k=2)
    return float(dist[:, 1].mean())


@pytest.mark.parametrize("case", ["cloud", "duplicates", "line", "plane", "two_points"])
def test_mean_nn_distance_is_exact(case):
    rng = np.random.default_rng(3)
    pts = rng.normal(0.0, [40.0, 20.0, 5.0], (3000, 3))
    if case == "duplicates":
        pts[:500] = pts[500:1000]  # their nearest other point is at distance 0
    elif case == "line":
        pts = np.zeros((200, 3))
        pts[:, 2] = np.sort(rng.uniform(0, 100, 200))
    elif case == "plane":  # flat across the widest axis: many points share a coordinate
        pts[:, 2] = np.round(pts[:, 2])
        pts[:, 0] = 0.0
    elif case == "two_points":
        pts = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    assert mean_nn_distance(pts, max_queries=None) == pytest.approx(_tree_mean_nn(pts), rel=1e-12)
    if len(pts) > 512:  # the subsampled estimate queries the same random points as before
        q = np.random.default_rng(5).choice(len(pts), 512, replace=False)
        assert mean_nn_distance(pts, 512, rng=5) == pytest.approx(_tree_mean_nn(pts, q), rel=1e-12)
    if case == "duplicates":
        assert mean_nn_distance(pts[:1000], max_queries=None) == 0.0
    assert np.isnan(mean_nn_distance(pts[:1], max_queries=None))


def _smallest_sine(p: np.ndarray) -> np.ndarray:
    """Reference: sine of the smallest angle of each triangle p (H, 3, D) via the law of sines."""
    if p.shape[2] == 2:
        p = np.concatenate([p, np.zeros((*p.shape[:2], 1))], axis=2)
    e = [p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]]
    ln = np.sort(np.stack([np.linalg.norm(x, axis=1) for x in e], 1), 1)
    area2 = np.linalg.norm(np.cross(e[0], e[1]), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return area2 / (ln[:, 1] * ln[:, 2])


def test_degenerate_samples_match_the_smallest_angle():
    rng = np.random.default_rng(4)
    obj, img = rng.normal(size=(2000, 4, 3)), rng.normal(size=(2000, 4, 2))
    obj[:100, 2] = obj[:100, 0] + 0.3 * (obj[:100, 1] - obj[:100, 0])  # collinear in 3D
    img[100:200, 1] = img[100:200, 0]  # coincident in the image
    obj[200:210, 0] = np.nan
    thin = rng.normal(size=(100, 3)) * 1e-4  # nearly collinear: on both sides of the threshold
    obj[300:400, 2] = obj[300:400, 0] + 0.5 * (obj[300:400, 1] - obj[300:400, 0]) + thin
    expected = ~(_smallest_sine(obj[:, :3]) >= _DEGENERATE_SIN) | ~(_smallest_sine(img[:, :3]) >= _DEGENERATE_SIN)
    got = degenerate(obj, img)
    np.testing.assert_array_equal(got, expected)
    assert got[:210].all() and 0 < got[300:400].sum() < 100 and got[400:].sum() < 20


def test_cholesky_solve6():
    rng = np.random.default_rng(6)
    M = rng.normal(size=(6, 6))
    A, b, x = M @ M.T + 0.1 * np.eye(6), rng.normal(size=6), np.empty(6)
    assert _cholesky_solve6(A, b, x)
    np.testing.assert_allclose(A @ x, b, atol=1e-10)
    singular = np.outer(M[0], M[0])  # rank 1: not positive definite
    assert not _cholesky_solve6(singular, b, x)
