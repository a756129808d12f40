"""solve_pose's ``prior``: the tracker's pose scored as one more hypothesis (the default path unchanged)."""

from __future__ import annotations

import numpy as np
import pytest

from hccepose.pnp import solve_pose
from tests.test_pnp import HALF, R0, T0, K, angle_deg, box_maps, rot


@pytest.fixture(scope="module")
def noisy():
    """The box's maps with 85 % of the pixels' points replaced by random points inside the box: one or two
    random minimal sets almost never hold four clean pixels."""
    mask, front, back, grid = box_maps(R0, T0)
    rng = np.random.default_rng(3)
    front, back = front.copy(), back.copy()
    idx = np.argwhere(mask)
    bad = idx[rng.random(len(idx)) < 0.85]
    front[bad[:, 0], bad[:, 1]] = rng.uniform(-HALF, HALF, (len(bad), 3))
    back[bad[:, 0], bad[:, 1]] = rng.uniform(-HALF, HALF, (len(bad), 3))
    return mask, front, back, grid


@pytest.mark.parametrize("scoring", ["marginal", "count"])
def test_a_near_prior_wins_where_few_hypotheses_fail(noisy, scoring):
    mask, front, back, grid = noisy
    R_prior, t_prior = rot([0.2, 1.0, 0.1], 2.0) @ R0, T0 + np.array([2.0, -1.5, 4.0])
    blind = [solve_pose(mask, front, back, grid, K, iterations=2, rng=s, scoring=scoring) for s in range(5)]
    seeded = [solve_pose(mask, front, back, grid, K, iterations=2, rng=s, scoring=scoring,
                         prior=(R_prior, t_prior)) for s in range(5)]
    assert max(angle_deg(r.R, R0) if r.R is not None and np.isfinite(r.R).all() else 180.0 for r in blind) > 5.0
    for r in seeded:
        assert r.success, r.reason
        # refined from the prior (2 deg off) towards the clean points' pose (count: least squares on its inliers)
        assert angle_deg(r.R, R0) < (0.5 if scoring == "marginal" else 1.5)
        assert np.linalg.norm(r.t - T0) < (2.0 if scoring == "marginal" else 4.0)  # the prior: 4.7 mm off


def test_a_wrong_prior_loses_to_the_hypotheses():
    mask, front, back, grid = box_maps(R0, T0)
    res = solve_pose(mask, front, back, grid, K, rng=0, prior=(rot([1.0, 0.0, 0.0], 90.0) @ R0, T0 + 80.0))
    assert res.success and angle_deg(res.R, R0) < 0.05


def test_prior_none_or_not_finite_is_the_default_path():
    mask, front, back, grid = box_maps(R0, T0)
    base = solve_pose(mask, front, back, grid, K, rng=1)
    nan = solve_pose(mask, front, back, grid, K, rng=1, prior=(np.full((3, 3), np.nan), np.full(3, np.nan)))
    for other in (solve_pose(mask, front, back, grid, K, rng=1, prior=None), nan):
        assert np.array_equal(base.R, other.R) and np.array_equal(base.t, other.t)
        assert base.confidence == other.confidence and base.hypothesis_inliers == other.hypothesis_inliers


def test_a_prior_of_another_shape_raises():
    mask, front, back, grid = box_maps(R0, T0)
    with pytest.raises(ValueError, match="prior"):
        solve_pose(mask, front, back, grid, K, prior=(np.eye(2), np.zeros(3)))
