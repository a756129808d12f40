"""The constrained RANSAC-PnP of HccePose(BF) (paper Sec. 3.1): from a crop's predicted front/back object
coordinates to the pose.

Inputs are a crop mask, the predicted front- and back-surface object coordinates of every crop pixel (mm,
object frame), the image point (u, v) of every crop pixel in the full image (``core.geometry.crop_pixel_grid``)
and the full-image intrinsics K. The steps, one module each:

1. :mod:`~hccepose.pnp.correspondences`: the ultra-dense point sets per pixel (strategies f, b, bf, bfu).
2. :mod:`~hccepose.pnp.hypotheses`: ``iterations`` minimal sets of 4 distinct pixels, one point of each.
3. :mod:`~hccepose.pnp.minimal`: P3P per minimal set (numba Grunert by default, or OpenCV's AP3P).
4. :mod:`~hccepose.pnp.inliers`: every hypothesis scored at once by counting the scored points (f: front, b:
   back, bf/bfu: front and back) that reproject within ``threshold_px``.
5. :mod:`~hccepose.pnp.refine`: Levenberg-Marquardt on the best hypothesis's inliers (two rounds: refine,
   re-select inliers, refine), by default on the object-space error (each point's distance from its pixel's
   ray), which is unbiased when the errors are in the predicted 3D points.

The result reports the inlier count of the final pose and confidence = inliers / scored points.
Never raises on bad *data* (fewer than 4 usable pixels, NaN coordinates, degenerate samples): it returns
``PnPResult(success=False, reason=...)``. Bad *arguments* (shapes, unknown strategy) raise ValueError.
Deterministic for a given seed/Generator (``rng=None`` means seed 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hccepose.core.camera import check_intrinsics
from hccepose.pnp.correspondences import STRATEGIES, as_rng, dense_correspondences
from hccepose.pnp.hypotheses import MIN_SET, sample_hypotheses
from hccepose.pnp.inliers import count_inliers, inlier_mask
from hccepose.pnp.minimal import MINIMAL_SOLVERS, solve_minimal
from hccepose.pnp.refine import REFINE_ERRORS, refine_pose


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
    return (mask.astype(bool), *arrays, check_intrinsics(K))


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
    if minimal_solver not in MINIMAL_SOLVERS:
        raise ValueError(f"minimal_solver must be one of {MINIMAL_SOLVERS}, got {minimal_solver!r}")
    if refine_error not in REFINE_ERRORS:
        raise ValueError(f"refine_error must be one of {REFINE_ERRORS}, got {refine_error!r}")
    if not (np.isfinite(threshold_px) and threshold_px > 0):
        raise ValueError(f"threshold_px must be a positive number, got {threshold_px}")
    mask, front_xyz, back_xyz, pixel_uv, K = _check_inputs(mask, front_xyz, back_xyz, pixel_uv, K)
    rng = as_rng(rng)
    corr = dense_correspondences(mask, front_xyz, back_xyz, pixel_uv, strategy, rng=rng)
    info = dict(n_pixels=corr.n_pixels, n_correspondences=corr.n_correspondences, n_scored=corr.score_xyz.shape[0])
    info["d_bar"] = corr.d_bar
    if corr.n_pixels < MIN_SET:
        return _fail(f"fewer than {MIN_SET} usable pixels ({corr.n_pixels})", strategy, **info)
    hyp = sample_hypotheses(corr, int(iterations), rng)
    Rs, ts = solve_minimal(hyp, K, minimal_solver)
    info["valid_hypotheses"] = int(Rs.shape[0])
    if Rs.shape[0] == 0:
        return _fail(f"all {iterations} minimal samples were degenerate or unsolvable", strategy, **info)
    xyz, uv = np.ascontiguousarray(corr.score_xyz), np.ascontiguousarray(corr.score_uv)
    counts = count_inliers(Rs, ts, K, xyz, uv, threshold_px)
    best = int(np.argmax(counts))
    info["hypothesis_inliers"] = int(counts[best])
    if counts[best] < MIN_SET:
        return _fail(f"best hypothesis has only {int(counts[best])} inliers", strategy, **info)
    R, t = Rs[best].copy(), ts[best].copy()
    inl = inlier_mask(R, t, K, xyz, uv, threshold_px)
    if refine:
        for _ in range(2):
            R_ref, t_ref = refine_pose(R, t, K, xyz[inl], uv[inl], error=refine_error)
            new = inlier_mask(R_ref, t_ref, K, xyz, uv, threshold_px)
            if new.sum() < MIN_SET or not (np.all(np.isfinite(R_ref)) and np.all(np.isfinite(t_ref))):
                break  # keep the last pose with support
            R, t, inl = R_ref, t_ref, new
    n_in = int(inl.sum())
    if n_in < MIN_SET or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return _fail(f"refined pose has only {n_in} inliers", strategy, **info)
    return PnPResult(True, R, t, n_in, n_in / xyz.shape[0], "", strategy, inlier_mask=inl, **info)
