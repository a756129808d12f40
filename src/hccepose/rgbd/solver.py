"""The pose of one detection from its predicted front-surface coordinates, the RGB pose and a depth image.

1. Each mask pixel's predicted front point q (object frame) is paired with the measured point p of the depth
   pixel under it (:func:`~hccepose.rgbd.depth.sample_depth`): one 3D-3D correspondence per pixel.
2. Checks that fall back to the RGB pose (``modality="rgb"``, ``fallback`` saying why): too few mask pixels with
   depth (none at all, holes, a depth image of the wrong scene), or a measured shape that is not the predicted
   one's size (the median ratio of point distances off 1 by more than ``max_scale_error``: a wrong depth_scale).
3. RANSAC over the correspondences (:func:`~hccepose.rgbd.ransac.ransac_rigid`, threshold ``depth_threshold`` x
   the diameter).
4. Fusion with the 2D-3D evidence: the RGB pose and the 3D-3D pose are both scored per mask pixel, each pixel by
   what measures it: a pixel with depth counts when the pose's point lies within the threshold of the measured
   one, a pixel without depth when it reprojects within the RGB threshold (pixels). The higher score wins.
5. Point-to-plane ICP of the model's visible surface against the depth points from the winner
   (:func:`~hccepose.rgbd.icp.icp_point_to_plane`), when the object's surface is known, anchored by the winner's
   inlier correspondences (weighted by their noise against the surface's) so that the texture still fixes what
   the shape cannot.

The confidence is the share of the mask's depth points that the final pose's surface explains (ICP fitness; the
fused score's inlier share without a surface)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from hccepose.rgbd.depth import masked_points, sample_depth
from hccepose.rgbd.icp import icp_point_to_plane
from hccepose.rgbd.kabsch import similarity_scale
from hccepose.rgbd.ransac import ransac_rigid, residuals
from hccepose.rgbd.settings import RGBDSettings
from hccepose.rgbd.surface import ModelSurface


@dataclass(eq=False)
class RGBDResult:
    """The depth path's pose. ``modality``: "rgbd" when depth set the pose, "rgb" when it fell back (``fallback``
    says why; R, t, success are then the RGB pose's). ``start``: which pose won the fusion ("rgb" or "depth");
    ``icp``: whether ICP refined it; ``n_depth`` / ``n_mask``: mask pixels with depth / all; ``scale``: the
    measured-to-predicted size ratio; ``timings_ms``: per step."""

    success: bool
    R: np.ndarray
    t: np.ndarray
    confidence: float
    modality: str
    fallback: str = ""
    start: str = ""
    icp: bool = False
    n_depth: int = 0
    n_mask: int = 0
    scale: float = float("nan")
    icp_fitness: float = float("nan")
    icp_rmse: float = float("nan")
    timings_ms: dict[str, float] = field(default_factory=dict)


def _project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    z = points[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (points @ K.T)[:, :2] / z
    return np.where(z > 0, uv, np.nan)


def fused_score(R: np.ndarray, t: np.ndarray, q_depth: np.ndarray, p_depth: np.ndarray, q_flat: np.ndarray,
                uv_flat: np.ndarray, K: np.ndarray, threshold_mm: float, threshold_px: float) -> int:
    """Mask pixels the pose explains: those with depth within ``threshold_mm`` of their measured point, those
    without depth (``q_flat`` / ``uv_flat``) reprojecting within ``threshold_px``."""
    n = int(np.count_nonzero(residuals(R, t, q_depth, p_depth) < threshold_mm))
    if q_flat.shape[0]:
        err = np.linalg.norm(_project(q_flat @ R.T + t, K) - uv_flat, axis=1)
        n += int(np.count_nonzero(err < threshold_px))
    return n


def solve_pose_rgbd(mask: np.ndarray, front_xyz: np.ndarray, pixel_uv: np.ndarray, K: np.ndarray,
                    depth: np.ndarray, diameter: float, rgb_R: np.ndarray, rgb_t: np.ndarray, rgb_success: bool,
                    threshold_px: float, surface: ModelSurface | None = None,
                    settings: RGBDSettings | None = None, rng=None, image_mask: np.ndarray | None = None
                    ) -> RGBDResult:
    """See the module docstring. ``mask`` (h, w), ``front_xyz`` (h, w, 3) object mm, ``pixel_uv`` (h, w, 2) image
    points of the crop pixels, ``depth`` (H, W) mm of the whole image (checked by the caller:
    :func:`~hccepose.rgbd.depth.check_depth`), the RGB PnP's pose and success, its inlier threshold (pixels).
    ``image_mask`` (H, W): the predicted mask at image resolution; ICP then aligns the depth pixels under it
    (finer than the crop's output pixels), else the crop pixels' samples."""
    cfg = settings or RGBDSettings()
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(0 if rng is None else rng)
    t0 = time.perf_counter()
    rgb_R, rgb_t = np.asarray(rgb_R, dtype=np.float64), np.asarray(rgb_t, dtype=np.float64)
    usable = np.asarray(mask, bool) & np.all(np.isfinite(front_xyz), axis=2)
    samples = sample_depth(depth, pixel_uv, K, usable)
    with_depth = usable & samples.valid
    n_mask, n_depth = int(usable.sum()), int(with_depth.sum())
    q, p = front_xyz[with_depth].astype(np.float64), samples.points[with_depth]
    ms = {"depth_sample": (time.perf_counter() - t0) * 1e3}

    def fallback(reason: str, scale: float = float("nan")) -> RGBDResult:
        return RGBDResult(bool(rgb_success), rgb_R, rgb_t, float("nan"), "rgb", reason + "; RGB pose kept",
                          n_depth=n_depth, n_mask=n_mask, scale=scale, timings_ms=ms)

    need = max(cfg.min_depth_pixels, int(np.ceil(cfg.min_depth_fraction * n_mask)))
    if n_depth < need:
        return fallback(f"depth: {n_depth} of {n_mask} mask pixels have depth (at least {need} needed)")
    scale = similarity_scale(q, p, rng, min_separation=0.1 * diameter)
    if not np.isfinite(scale):
        return fallback("depth: the predicted points lie too close together to compare their size with the "
                        "measured ones")
    if not 1 / cfg.max_scale_error <= scale <= cfg.max_scale_error:
        return fallback(f"depth: the measured points span {scale:.3g}x the predicted object's size (a wrong "
                        f"depth_scale?)", scale)
    tau = cfg.depth_threshold * diameter
    t1 = time.perf_counter()
    fit = ransac_rigid(q, p, tau, cfg.depth_iterations, rng)
    t2 = time.perf_counter()
    ms["ransac"] = (t2 - t1) * 1e3
    no_depth = usable & ~samples.valid
    q_flat, uv_flat = front_xyz[no_depth].astype(np.float64), pixel_uv[no_depth].astype(np.float64)
    candidates = []
    if np.all(np.isfinite(rgb_R)) and np.all(np.isfinite(rgb_t)):
        candidates.append(("rgb", rgb_R, rgb_t))
    if fit is not None:
        candidates.append(("depth", fit.R, fit.t))
    if not candidates:
        return fallback("depth: RANSAC found no rigid pose and the RGB PnP none either", scale)
    scores = [fused_score(R, t, q, p, q_flat, uv_flat, K, tau, threshold_px) for _, R, t in candidates]
    best = int(np.argmax(scores))
    start, R, t = candidates[best]
    confidence = scores[best] / max(n_mask, 1)
    t3 = time.perf_counter()
    ms["fusion"] = (t3 - t2) * 1e3
    result = RGBDResult(True, R, t, confidence, "rgbd", start=start, n_depth=n_depth, n_mask=n_mask, scale=scale,
                        timings_ms=ms)
    if surface is not None:
        pick = slice(None) if n_depth <= cfg.icp_points else rng.choice(n_depth, cfg.icp_points, replace=False)
        res = residuals(R, t, q[pick], p[pick])
        near = res < tau  # anchors: the start pose's inlier correspondences
        sigma = 1.4826 * float(np.median(res[near])) / np.sqrt(3.0) if near.any() else tau
        scene = p[pick]
        if image_mask is not None:
            dense = masked_points(depth, K, image_mask)
            if dense.shape[0] >= scene.shape[0]:
                scene = dense if len(dense) <= cfg.icp_points else \
                    dense[rng.choice(len(dense), cfg.icp_points, replace=False)]
        icp = icp_point_to_plane(R, t, scene, surface, max_distance=2 * tau,
                                 min_distance=cfg.icp_min_distance * diameter, rounds=cfg.icp_rounds,
                                 anchors=(q[pick][near], p[pick][near]), anchor_sigma=max(sigma, 1e-3 * diameter))
        if icp is not None and np.all(np.isfinite(icp.R)) and np.all(np.isfinite(icp.t)):
            result.R, result.t, result.icp = icp.R, icp.t, True
            result.confidence, result.icp_fitness, result.icp_rmse = icp.fitness, icp.fitness, icp.rmse
        ms["icp"] = (time.perf_counter() - t3) * 1e3
    result.success = result.confidence >= cfg.depth_min_confidence
    return result
