"""The second-round PnP: marginalised scoring, the robust refinement, adaptive stopping, the confidence and the
degenerate inputs (analytic box maps of tests/test_pnp.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from test_pnp import HALF, R0, T0, K, angle_deg, box_maps, rot

from hccepose.core.geometry import project
from hccepose.pnp import dense_correspondences, solve_pose
from hccepose.pnp.confidence import POSE_SPREAD, pose_confidence, pose_spread, refit_displacement
from hccepose.pnp.inliers import marginal_scores, reprojection_errors
from hccepose.pnp.refine import _object_space_normal_equations, pixel_rays, robust_scale
from hccepose.pnp.solver import _needed


@pytest.fixture(scope="module")
def maps():
    return box_maps(R0, T0)


def noisy_maps(maps, sigma_mm: float, outliers: float, seed: int):
    """The box maps with Gaussian 3D noise on every point and a share of pixels replaced by random box points."""
    mask, front, back, grid = maps
    rng = np.random.default_rng(seed)
    front = front + rng.normal(0.0, sigma_mm, front.shape)
    back = back + rng.normal(0.0, sigma_mm, back.shape)
    idx = np.argwhere(mask)
    bad = idx[rng.random(len(idx)) < outliers]
    front[bad[:, 0], bad[:, 1]] = rng.uniform(-HALF, HALF, (len(bad), 3))
    back[bad[:, 0], bad[:, 1]] = rng.uniform(-HALF, HALF, (len(bad), 3))
    return mask, front, back, grid


def test_object_space_normal_equations_match_the_explicit_jacobian():
    """The kernel's closed-form sums equal sum_i w_i J_i^T J_i and sum_i w_i J_i^T r_i with J_i = P_i M_i."""
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-40, 40, (50, 3))
    uv = rng.uniform(200, 400, (50, 2))
    w = rng.uniform(0.0, 2.0, 50)
    R, t = rot([0.3, -1.0, 0.4], 35.0), np.array([5.0, -8.0, 480.0])
    rays = pixel_rays(K, uv)
    JtJ, Jtr, cost = _object_space_normal_equations(R, t, rays, xyz, w)
    ref_JtJ, ref_Jtr, ref_cost = np.zeros((6, 6)), np.zeros(6), 0.0
    for X, v, wi in zip(xyz, rays, w):
        Xc = R @ X + t
        P = np.eye(3) - np.outer(v, v)
        skew = np.array([[0, -Xc[2], Xc[1]], [Xc[2], 0, -Xc[0]], [-Xc[1], Xc[0], 0]])
        J = P @ np.hstack([-skew, np.eye(3)])
        r = P @ Xc
        ref_JtJ += wi * J.T @ J
        ref_Jtr += wi * J.T @ r
        ref_cost += wi * r @ r
    np.testing.assert_allclose(JtJ, ref_JtJ, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(Jtr, ref_Jtr, rtol=1e-9, atol=1e-6)
    assert cost == pytest.approx(ref_cost, rel=1e-12)


def test_marginal_scores_match_numpy():
    rng = np.random.default_rng(1)
    xyz = rng.uniform(-50, 50, (300, 3))
    uv = project(K, R0, T0, xyz) + rng.normal(0.0, 3.0, (300, 2))
    Rs = np.stack([R0, rot([1, 0, 0], 2.0) @ R0, R0])
    ts = np.stack([T0, T0 + [3.0, 0.0, 0.0], -T0])  # the last pose: every point behind the camera
    taus = np.array([1.0, 2.0, 4.0, 8.0])
    scores, counts = marginal_scores(Rs, ts, K, xyz, uv, taus, 2.0)
    for h in range(2):
        e = np.linalg.norm(project(K, Rs[h], ts[h], xyz) - uv, axis=1)
        ref = np.clip(1.0 - e[:, None] ** 2 / taus**2, 0.0, None).sum()
        assert scores[h] == pytest.approx(ref, rel=1e-9)
        assert counts[h] == int((e < 2.0).sum())
    assert scores[2] == 0.0 and counts[2] == 0
    assert scores[0] > scores[1]


def test_robust_scale_of_rayleigh_errors():
    rng = np.random.default_rng(2)
    e = np.linalg.norm(rng.normal(0.0, 2.0, (20000, 2)), axis=1)
    e = np.concatenate([e, rng.uniform(50.0, 200.0, 8000)])  # outliers beyond the cap do not count
    assert robust_scale(e, 40.0) == pytest.approx(2.0, rel=0.03)
    assert np.isnan(robust_scale(e, 1e-6))


def test_adaptive_stop_count():
    assert _needed(1.0, 0.99) == 1.0
    assert _needed(0.5, 0.99) == pytest.approx(np.log(0.01) / np.log(1 - 0.125))
    assert _needed(0.0, 0.99) == np.inf


def test_clean_maps_stop_early_and_noisy_maps_use_more(maps):
    mask, front, back, grid = maps
    exact = solve_pose(mask, front, back, grid, K, rng=0, stop_probability=0.99)
    assert exact.success and exact.hypotheses == 30  # the first batch holds an all-inlier triple with p > 0.99
    full = solve_pose(mask, front, back, grid, K, rng=0, stop_probability=1.0)
    assert full.hypotheses == 150
    hard = solve_pose(*noisy_maps(maps, 3.0, 0.3, seed=3), K, rng=0, stop_probability=0.99)
    assert hard.success and hard.hypotheses > 30
    assert solve_pose(mask, front, back, grid, K, rng=0).hypotheses == 150  # the default draws all


def test_marginal_scoring_beats_the_inlier_count_under_noise(maps):
    """3D noise of 3 mm (about 3.5 px at this depth) and 30 % gross outliers: at a 2 px threshold the inlier
    count's fit is starved; the marginalised score with the robust refinement is several times more accurate
    and hardly depends on the threshold."""
    rot_err = {"marginal": {}, "count": {}}
    for seed in range(3):
        data = noisy_maps(maps, 3.0, 0.3, seed)
        for scoring in rot_err:
            for thr in (1.5, 4.0):
                res = solve_pose(*data, K, threshold_px=thr, rng=seed, scoring=scoring)
                assert res.success, res.reason
                rot_err[scoring].setdefault(thr, []).append(angle_deg(res.R, R0))
                if scoring == "marginal":
                    assert np.linalg.norm(res.t - T0) < 3.0
                    assert 1.5 < res.sigma_px < 6.0
                    assert res.refined_by == "robust"  # Gaussian noise wider than the threshold
    marginal = np.mean(rot_err["marginal"][1.5] + rot_err["marginal"][4.0])
    count = np.mean(rot_err["count"][1.5] + rot_err["count"][4.0])
    assert marginal < 0.25 * count, (marginal, count)  # measured 0.60 against 3.86 degrees
    assert marginal < 1.0, (marginal, count)


def test_confidence_separates_the_pose_from_wrong_ones(maps):
    mask, front, back, grid = maps
    corr = dense_correspondences(mask, front, back, grid, "bfu")
    assert pose_confidence(R0, T0, K, corr) == pytest.approx(1.0, abs=1e-9)  # exact points: no spread
    assert pose_confidence(rot([0, 1, 0], 20.0) @ R0, T0, K, corr) < 0.3
    assert pose_confidence(R0, T0 + [0.0, 15.0, 0.0], K, corr) < 0.3
    res = solve_pose(*noisy_maps(maps, 2.0, 0.3, seed=5), K, rng=0)
    assert res.success and 0.35 < res.confidence < 0.75  # about the 70 % clean pixels, times the spread factor


def test_front_behind_back_lowers_the_confidence(maps):
    """Swapping the front and back maps keeps every reprojection exact but puts each front point behind its
    back point: the depth-order test rejects the pixels (bf / bfu), the f strategy cannot tell."""
    mask, front, back, grid = maps
    thick = np.linalg.norm(front - back, axis=-1) > 5.0  # pixels where the order is visible
    m = mask & thick
    swapped = dense_correspondences(m, back, front, grid, "bfu")
    assert pose_confidence(R0, T0, K, swapped) == 0.0
    assert pose_confidence(R0, T0, K, dense_correspondences(m, back, front, grid, "f")) == pytest.approx(1.0, abs=1e-9)


def _bench():
    spec = importlib.util.spec_from_file_location("bench_pnp", Path(__file__).parents[1] / "benchmarks" / "pnp.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_degenerate_catalogue_reports_no_success():
    """The benchmark's catalogue (4 / 5 pixels, random, collinear, identical or NaN points, one image row):
    every case is success=False, for the reason it should be."""
    out = _bench().degenerate_catalogue(np.random.default_rng(0))
    assert out.pop("wrong_reported_as_success") == 0
    assert all(not r["success"] for r in out.values())
    assert "fewer than 6" in out["4_pixels"]["reason"] and "fewer than 6" in out["5_pixels"]["reason"]
    assert "one line" in out["collinear_points"]["reason"]
    assert "coincide" in out["identical_points"]["reason"]
    assert "(0)" in out["nan_points"]["reason"]
    assert "image line" in out["one_image_row"]["reason"]
    for i in range(5):  # no hypothesis with support, or a pose that explains almost no pixel
        r = out[f"random_points_{i}"]
        assert ("confidence" in r["reason"] or "inliers" in r["reason"]) and r["confidence"] < 0.05


def test_low_confidence_keeps_the_pose_but_not_success(maps):
    data = noisy_maps(maps, 2.0, 0.3, seed=6)
    res = solve_pose(*data, K, rng=0, min_confidence=0.99)
    assert not res.success and "below 0.99" in res.reason
    assert np.isfinite(res.R).all() and angle_deg(res.R, R0) < 1.0
    with pytest.raises(ValueError, match="min_confidence"):
        solve_pose(*data, K, min_confidence=1.5)
    with pytest.raises(ValueError, match="scoring"):
        solve_pose(*data, K, scoring="best")


def test_reprojection_errors_behind_the_camera():
    xyz = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1000.0]])
    e, z = reprojection_errors(np.eye(3), np.array([0.0, 0.0, 500.0]), K, xyz, np.array([[K[0, 2], K[1, 2]]] * 2))
    assert e[0] == pytest.approx(0.0, abs=1e-9) and np.isinf(e[1])
    np.testing.assert_allclose(z, [500.0, -500.0])


def test_pose_spread_is_the_propagated_covariance():
    """The closed form equals the explicit mean over points of tr(M_i Cov M_i^T), M_i = d x_cam / d(w, dt) =
    [-[x_cam]x | I], with Cov = sigma^2 (J^T W J)^-1 of the object-space residuals."""
    rng = np.random.default_rng(7)
    R, t = rot([0.2, 1.0, -0.3], 25.0), np.array([10.0, -5.0, 450.0])
    xyz = rng.uniform(-40, 40, (400, 3))
    uv = project(K, R, t, xyz + rng.normal(0.0, 1.5, xyz.shape))
    w = (rng.random(400) < 0.8).astype(float)
    rays = pixel_rays(K, uv)
    JtJ, _, cost = _object_space_normal_equations(R, t, rays, xyz, w)
    cov = cost / (w.sum() - 6) * np.linalg.inv(JtJ)
    total = 0.0
    for X in (xyz @ R.T + t)[w > 0]:
        skew = np.array([[0, -X[2], X[1]], [X[2], 0, -X[0]], [-X[1], X[0], 0]])
        M = np.hstack([-skew, np.eye(3)])
        total += np.trace(M @ cov @ M.T)
    assert pose_spread(R, t, K, xyz, uv, w) == pytest.approx(np.sqrt(total / w.sum()), rel=1e-9)
    noisier = project(K, R, t, xyz + rng.normal(0.0, 6.0, xyz.shape))  # four times the noise
    assert pose_spread(R, t, K, xyz, noisier, w) > 2.5 * pose_spread(R, t, K, xyz, uv, w)  # it scales with sigma
    assert pose_spread(R, t, K, xyz[:5], uv[:5], np.ones(5)) == np.inf  # fewer points than parameters


def test_confidence_falls_with_the_pose_spread(maps):
    """Same agreeing pixels, noisier points: the share is about the same but the pose is less certain, so the
    confidence is lower, by the factor 1 / (1 + (c + m) / POSE_SPREAD) (m: the small move of the robust refit
    from the true pose to the noisy points' optimum)."""
    mask, front, back, grid = maps
    corr_clean = dense_correspondences(mask, front, back, grid, "bfu")
    rng = np.random.default_rng(8)
    noisy = [front + rng.normal(0.0, 1.0, front.shape), back + rng.normal(0.0, 1.0, back.shape)]
    corr_noisy = dense_correspondences(mask, *noisy, grid, "bfu")
    clean, noisy_conf = pose_confidence(R0, T0, K, corr_clean), pose_confidence(R0, T0, K, corr_noisy)
    assert noisy_conf < clean
    xyz = np.concatenate([corr_noisy.last, corr_noisy.first])
    spread = pose_spread(R0, T0, K, xyz, np.concatenate([corr_noisy.uv, corr_noisy.uv]), np.ones(len(xyz)))
    extent = 2.0 * np.sqrt(np.mean(np.sum(np.square(xyz - xyz.mean(0)), axis=1)))
    moved = refit_displacement(R0, T0, K, corr_noisy)
    assert 0.0 < moved < spread
    assert noisy_conf == pytest.approx(1.0 / (1.0 + (spread + moved) / extent / POSE_SPREAD), rel=0.02)


def test_confidence_falls_with_the_distance_from_the_robust_fit(maps):
    """A pose 8 mm too far, whose points all still reproject within the tolerance: the robust refit from it
    returns to the true pose, so m is the 8 mm shift and the confidence is 1 / (1 + (c + m) / extent /
    POSE_SPREAD), c the (now nonzero) spread at that pose; at the true pose of exact points m is 0."""
    mask, front, back, grid = maps
    corr = dense_correspondences(mask, front, back, grid, "bfu")
    assert refit_displacement(R0, T0, K, corr) == pytest.approx(0.0, abs=1e-6)
    far = T0 + np.array([0.0, 0.0, 8.0])
    moved = refit_displacement(R0, far, K, corr)
    assert moved == pytest.approx(8.0, rel=0.02)
    xyz = np.concatenate([corr.last, corr.first])
    extent = 2.0 * np.sqrt(np.mean(np.sum(np.square(xyz - xyz.mean(0)), axis=1)))
    spread = pose_spread(R0, far, K, xyz, np.concatenate([corr.uv, corr.uv]), np.ones(len(xyz)))
    assert spread < moved
    expected = 1.0 / (1.0 + (spread + moved) / extent / POSE_SPREAD)
    assert pose_confidence(R0, far, K, corr) == pytest.approx(expected, rel=0.01)
