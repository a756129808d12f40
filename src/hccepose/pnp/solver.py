"""The constrained RANSAC-PnP of HccePose(BF) (paper Sec. 3.1): from a crop's predicted front/back object
coordinates to the pose.

Inputs are a crop mask, the predicted front- and back-surface object coordinates of every crop pixel (mm,
object frame), the image point (u, v) of every crop pixel in the full image (``core.geometry.crop_pixel_grid``)
and the full-image intrinsics K. The steps, one module each:

1. :mod:`~hccepose.pnp.correspondences`: the ultra-dense point sets per pixel (strategies f, b, bf, bfu);
   :mod:`~hccepose.pnp.confidence` rejects degenerate inputs (under 6 pixels, collinear or identical points).
2. :mod:`~hccepose.pnp.hypotheses`: up to ``iterations`` minimal sets of 4 distinct pixels, one point of each.
3. :mod:`~hccepose.pnp.minimal`: P3P per minimal set (numba Grunert by default, or OpenCV's AP3P).
4. :mod:`~hccepose.pnp.inliers`: the hypotheses scored over the scored points (f: front, b: back, bf/bfu:
   front and back). ``scoring="marginal"`` (the default): the MSAC kernel summed over the thresholds
   ``threshold_px * TAU_LADDER`` (0.5x to 4x; on a random subset of 1,024 points), so the ranking does not
   rest on guessing the noise scale;
   ``scoring="count"`` (the first round): the inlier count at ``threshold_px``. Hypotheses are solved and
   scored in batches of ``BATCH`` and the search stops once, with the best hypothesis's inlier ratio w at
   ``threshold_px``, the sets drawn so far would have held an all-inlier triple with probability
   ``stop_probability`` (n >= log(1 - p) / log(1 - w^3)). The stop is off by default (``stop_probability=1``):
   on the demo networks' val maps (GT boxes, seeds 0-2, 5 RANSAC seeds) stopping at 0.99 lost 0.006 ADD(-S)
   recall against drawing all 150 sets, and under the benchmark's noise at 2 px it never fires.
5. :mod:`~hccepose.pnp.refine`: Levenberg-Marquardt from the best hypothesis, by default on the object-space
   error (each point's distance from its pixel's ray), which is unbiased when the errors are in the predicted
   3D points. ``marginal``: two rounds of iteratively reweighted least squares with the Cauchy loss, its scale
   from the residuals' median (errors under the largest threshold), and, from the same hypothesis, the
   ``count`` refinement (on a subset of at most ``SUBSET_POINTS`` points); the pose with the higher
   marginalised score over all scored points is kept (``refined_by``). ``count``: two rounds of least squares
   on the inliers at ``threshold_px``.

The result reports the inliers at ``threshold_px`` of the final pose and the confidence of
:func:`~hccepose.pnp.confidence.pose_confidence` (the share of usable pixels the pose explains, lowered by the
pose's expected spread and by how far a robust refit moves it, in [0, 1]). A pose
whose confidence is below ``min_confidence`` (default ``MIN_CONFIDENCE``) is returned with ``success=False``
(R, t kept, ``reason`` saying so). Never raises on bad *data* (fewer than 6 usable pixels, NaN coordinates,
degenerate points): it returns ``PnPResult(success=False, reason=...)`` with NaN R, t. Bad *arguments* (shapes,
unknown strategy) raise ValueError. Deterministic for a given seed/Generator (``rng=None`` means seed 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hccepose.core.camera import check_intrinsics
from hccepose.pnp.confidence import degenerate_reason, pose_confidence
from hccepose.pnp.correspondences import STRATEGIES, as_rng, dense_correspondences
from hccepose.pnp.hypotheses import MIN_SET, Hypotheses, sample_hypotheses
from hccepose.pnp.inliers import count_inliers, inlier_mask, marginal_scores, reprojection_errors
from hccepose.pnp.minimal import MINIMAL_SOLVERS, solve_minimal
from hccepose.pnp.refine import REFINE_ERRORS, cauchy_weights, pixel_rays, refine_pose, robust_scale

#: How hypotheses are ranked and the pose refined (see the module docstring).
SCORINGS = ("marginal", "count")

#: The thresholds of the marginalised score, in units of ``threshold_px``.
TAU_LADDER = np.array([0.5, 1.0, 2.0, 4.0])

#: Hypotheses scored per batch of the adaptive search.
BATCH = 30

#: The robust refinement's first round runs on a random subset of at most this many scored points, and the
#: marginalised score ranks hypotheses on every other one of them (the second round takes all points).
SUBSET_POINTS = 2048

#: The refinements' Levenberg-Marquardt stops when a step lowers the cost by less than this share: a tighter
#: tolerance moves the poses by far less than their error and costs time (benchmarks/RESULTS.md, PnP).
REFINE_TOL = 1e-4

#: Levenberg-Marquardt steps of the robust refinement's second round (on all points, from near the optimum).
ROUND2_STEPS = 2

#: Below this confidence a pose is returned with success=False. Chosen on the demo networks' val splits (GT-box
#: maps of seeds 0-2, benchmarks/pnp_on_demo.py --split val): the largest level that keeps 99 % of the right poses
#: (ADD(-S) < 0.1 d; benchmarks/RESULTS.md). Random points give 0.000.
MIN_CONFIDENCE = 0.005


@dataclass(eq=False)
class PnPResult:
    """Outcome of :func:`solve_pose`. ``success`` False: ``reason`` says why; R, t are NaN, except for a pose
    whose confidence is below ``min_confidence`` (kept).

    ``inliers``: scored points within the threshold at the final pose; ``confidence``: the share of usable
    pixels the pose explains (:func:`~hccepose.pnp.confidence.pose_confidence`), in [0, 1]; ``inlier_ratio`` =
    inliers / n_scored; ``inlier_mask`` (n_scored,) over the scored points (bf/bfu: the n_pixels front points,
    then the back points); ``hypothesis_inliers``: the best hypothesis's count before refinement (marginal: on the
    scoring subset); ``hypotheses``: minimal sets drawn and solved up to the last one scored (the adaptive search
    may stop before ``iterations``); ``valid_hypotheses``: those of them that gave a pose; ``sigma_px``: the robust
    refinement's noise scale (NaN for ``count``); ``refined_by``: "robust" or "inliers", the refinement kept
    (marginal); ``n_correspondences``: all 2D-3D correspondences (interior
    included)."""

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
    hypotheses: int = 0
    inlier_ratio: float = 0.0
    sigma_px: float = float("nan")
    refined_by: str = ""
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
    *,
    scoring: str = "marginal",
    stop_probability: float = 1.0,
    min_confidence: float = MIN_CONFIDENCE,
    prior: tuple[np.ndarray, np.ndarray] | None = None,
) -> PnPResult:
    """Pose (R, t) of the object from predicted front/back coordinates with the constrained RANSAC-PnP.

    ``mask`` (H, W) bool, ``front_xyz``/``back_xyz`` (H, W, 3) object frame mm, ``pixel_uv`` (H, W, 2) image
    point of every crop pixel, ``K`` (3, 3) of the full image. ``iterations``: the most hypotheses;
    ``stop_probability``: the adaptive search's confidence (1, the default, draws all ``iterations``; 0.99
    stops once an all-inlier sample is that likely). ``prior``: a pose (R (3, 3), t (3,) mm) scored before the
    minimal sets as one more hypothesis (a tracker's previous or predicted pose): the search keeps it unless a
    minimal set scores higher, and the refinement starts from the winner. None (the default) leaves the search
    as it is. See the module docstring for the method.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    if int(iterations) < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    if minimal_solver not in MINIMAL_SOLVERS:
        raise ValueError(f"minimal_solver must be one of {MINIMAL_SOLVERS}, got {minimal_solver!r}")
    if refine_error not in REFINE_ERRORS:
        raise ValueError(f"refine_error must be one of {REFINE_ERRORS}, got {refine_error!r}")
    if scoring not in SCORINGS:
        raise ValueError(f"scoring must be one of {SCORINGS}, got {scoring!r}")
    if not (np.isfinite(threshold_px) and threshold_px > 0):
        raise ValueError(f"threshold_px must be a positive number, got {threshold_px}")
    if not 0.0 < stop_probability <= 1.0:
        raise ValueError(f"stop_probability must be in (0, 1], got {stop_probability}")
    if not 0.0 <= min_confidence <= 1.0:
        raise ValueError(f"min_confidence must be in [0, 1], got {min_confidence}")
    mask, front_xyz, back_xyz, pixel_uv, K = _check_inputs(mask, front_xyz, back_xyz, pixel_uv, K)
    prior = _check_prior(prior)
    rng = as_rng(rng)
    corr = dense_correspondences(mask, front_xyz, back_xyz, pixel_uv, strategy, rng=rng)
    info = dict(n_pixels=corr.n_pixels, n_correspondences=corr.n_correspondences, n_scored=corr.score_xyz.shape[0])
    info["d_bar"] = corr.d_bar
    reason = degenerate_reason(corr)
    if reason:
        return _fail(reason, strategy, **info)
    hyp = sample_hypotheses(corr, int(iterations), rng)
    xyz, uv = np.ascontiguousarray(corr.score_xyz), np.ascontiguousarray(corr.score_uv)
    if scoring == "count":
        found = _search_count(hyp, K, xyz, uv, threshold_px, minimal_solver, info, prior)
    else:
        sub = np.sort(rng.choice(len(xyz), SUBSET_POINTS, replace=False)) if len(xyz) > SUBSET_POINTS \
            else np.arange(len(xyz))
        scored = sub[::2] if len(sub) >= 2 * MIN_SET else sub
        found = _search_marginal(hyp, K, np.ascontiguousarray(xyz[scored]), np.ascontiguousarray(uv[scored]),
                                 threshold_px, minimal_solver, stop_probability, info, prior)
    if found is None:
        return _fail(f"all {info['hypotheses']} minimal samples were degenerate or unsolvable", strategy, **info)
    R, t = found
    if info["hypothesis_inliers"] < MIN_SET:
        return _fail(f"best hypothesis has only {info['hypothesis_inliers']} inliers", strategy, **info)
    if refine:
        if scoring == "count":
            R, t = _refine_inliers(R, t, K, xyz, uv, threshold_px, refine_error)
        else:
            R, t, info["sigma_px"], info["refined_by"] = _refine_best(R, t, K, xyz, uv, sub, threshold_px,
                                                                       refine_error)
    inl = inlier_mask(R, t, K, xyz, uv, threshold_px)
    n_in = int(inl.sum())
    info["inlier_ratio"] = n_in / xyz.shape[0]
    if n_in < MIN_SET or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return _fail(f"refined pose has only {n_in} inliers", strategy, **info)
    conf = pose_confidence(R, t, K, corr)
    if conf < min_confidence:
        return PnPResult(False, R, t, n_in, conf, f"confidence {conf:.3f} below {min_confidence:g}", strategy,
                         inlier_mask=inl, **info)
    return PnPResult(True, R, t, n_in, conf, "", strategy, inlier_mask=inl, **info)


def _check_prior(prior) -> tuple[np.ndarray, np.ndarray] | None:
    """``prior`` as float64 (R (3, 3), t (3,)); None stays None; ValueError for another shape; a prior that is
    not finite (a track's "no pose") is dropped."""
    if prior is None:
        return None
    try:
        R, t = (np.asarray(a, dtype=np.float64) for a in prior)
    except (TypeError, ValueError):
        raise ValueError("prior must be a pair (R, t)") from None
    if R.shape != (3, 3) or t.reshape(-1).shape != (3,):
        raise ValueError(f"prior must be R (3, 3) and t (3,), got shapes {R.shape} and {t.shape}")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return None
    return R, t.reshape(3)


def _search_count(hyp: Hypotheses, K, xyz, uv, threshold_px, solver, info,
                  prior=None) -> tuple[np.ndarray, np.ndarray] | None:
    """The first round's search: all hypotheses (and the ``prior`` pose, last), ranked by the inlier count at
    ``threshold_px``."""
    Rs, ts = solve_minimal(hyp, K, solver)
    info["hypotheses"], info["valid_hypotheses"] = int(hyp.rows.shape[0]), int(Rs.shape[0])
    if prior is not None:
        Rs, ts = np.concatenate([Rs, prior[0][None]]), np.concatenate([ts, prior[1][None]])
    if Rs.shape[0] == 0:
        return None
    counts = count_inliers(Rs, ts, K, xyz, uv, threshold_px)
    best = int(np.argmax(counts))
    info["hypothesis_inliers"] = int(counts[best])
    return Rs[best].copy(), ts[best].copy()


def _search_marginal(hyp: Hypotheses, K, xyz, uv, threshold_px, solver, stop_probability,
                     info, prior=None) -> tuple[np.ndarray, np.ndarray] | None:
    """The minimal sets solved and scored by the marginalised score in batches of ``BATCH`` (in drawing order)
    until the adaptive stop or the last batch; the ``prior`` pose, scored first, is the best until beaten."""
    taus = threshold_px * TAU_LADDER
    total = len(hyp)
    best_score, best_count, drawn, valid = -1.0, 0, 0, 0
    found = None
    if prior is not None:
        scores, counts = marginal_scores(prior[0][None], prior[1][None], K, xyz, uv, taus, threshold_px)
        best_score, best_count, found = float(scores[0]), int(counts[0]), (prior[0].copy(), prior[1].copy())
    while drawn < total:
        Rs, ts = solve_minimal(hyp.batch(drawn, drawn + BATCH), K, solver)
        drawn = min(drawn + BATCH, total)
        valid += Rs.shape[0]
        if Rs.shape[0]:
            scores, counts = marginal_scores(Rs, ts, K, xyz, uv, taus, threshold_px)
            h = int(np.argmax(scores))
            if scores[h] > best_score:
                best_score, best_count, found = float(scores[h]), int(counts[h]), (Rs[h].copy(), ts[h].copy())
        if stop_probability < 1.0 and drawn >= _needed(best_count / len(xyz), stop_probability):
            break
    info["hypotheses"], info["valid_hypotheses"], info["hypothesis_inliers"] = drawn, valid, best_count
    return found


def _needed(w: float, p: float) -> float:
    """Minimal sets needed to hold an all-inlier triple with probability p when a share w of points are inliers."""
    good = w**3
    if good >= 1.0:
        return 1.0
    if good <= 0.0:
        return np.inf
    return float(np.log1p(-p) / np.log1p(-good))


def _refine_inliers(R, t, K, xyz, uv, threshold_px, refine_error, tol: float = 1e-12,
                    rays: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The first round's refinement: least squares on the inliers (weight 1, the others 0), re-selected once."""
    if refine_error == "object" and rays is None:
        rays = pixel_rays(K, uv)
    inl = inlier_mask(R, t, K, xyz, uv, threshold_px)
    for _ in range(2):
        R_ref, t_ref = refine_pose(R, t, K, xyz, uv, error=refine_error, weights=inl.astype(np.float64), tol=tol,
                                   rays=rays)
        new = inlier_mask(R_ref, t_ref, K, xyz, uv, threshold_px)
        if new.sum() < MIN_SET or not (np.all(np.isfinite(R_ref)) and np.all(np.isfinite(t_ref))):
            break  # keep the last pose with support
        R, t, inl = R_ref, t_ref, new
    return R, t


def _refine_best(R, t, K, xyz, uv, sub, threshold_px, refine_error) -> tuple[np.ndarray, np.ndarray, float, str]:
    """Both refinements from the hypothesis, :func:`_refine_robust` and :func:`_refine_inliers` (on the subset
    ``sub``: all points of a mask of up to 1,024 pixels); the pose with the higher marginalised score over all
    scored points wins (the robust fit is the better one under Gaussian-like noise wider than the threshold, the
    inlier fit under a network's structured errors at times: benchmarks/pnp.py and benchmarks/pnp_on_demo.py).
    Started from the robust pose, the inlier fit won on the score under Gaussian noise with a biased depth."""
    rays = pixel_rays(K, uv) if refine_error == "object" else None
    R_r, t_r, sigma = _refine_robust(R, t, K, xyz, uv, sub, threshold_px, refine_error, rays)
    R_i, t_i = _refine_inliers(R, t, K, xyz[sub], uv[sub], threshold_px, refine_error, REFINE_TOL,
                               None if rays is None else rays[sub])
    scores, _ = marginal_scores(np.stack([R_r, R_i]), np.stack([t_r, t_i]), K, xyz, uv, threshold_px * TAU_LADDER,
                                threshold_px)
    if scores[1] > scores[0]:
        return R_i, t_i, sigma, "inliers"
    return R_r, t_r, sigma, "robust"


def _refine_robust(R, t, K, xyz, uv, sub, threshold_px, refine_error,
                   rays: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Two rounds of IRLS with the Cauchy loss, the first on the subset ``sub`` (from the hypothesis to
    near the optimum), the second on all scored points (``ROUND2_STEPS`` steps from there); each round's scale
    from its residuals. ``rays``: the points' :func:`~hccepose.pnp.refine.pixel_rays` (object error)."""
    cap = threshold_px * TAU_LADDER.max()
    sigma = float("nan")
    if refine_error == "object" and rays is None:
        rays = pixel_rays(K, uv)
    for points, steps in ((sub, 10), (slice(None), ROUND2_STEPS)):
        xyz_r, uv_r = xyz[points], uv[points]
        e, _ = reprojection_errors(R, t, K, xyz_r, uv_r)
        s = robust_scale(e, cap)
        if not np.isfinite(s) or s <= 0.0:
            break
        sigma = s
        w = cauchy_weights(e, sigma)
        if np.count_nonzero(w) < MIN_SET:
            break
        R_ref, t_ref = refine_pose(R, t, K, xyz_r, uv_r, steps, refine_error, weights=w, tol=REFINE_TOL,
                                   rays=None if rays is None else rays[points])
        if not (np.all(np.isfinite(R_ref)) and np.all(np.isfinite(t_ref))):
            break
        R, t = R_ref, t_ref
    return R, t, sigma
