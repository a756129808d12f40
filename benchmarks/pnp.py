"""Benchmark of the constrained RANSAC-PnP strategies (f, b, bf, bfu) against OpenCV's EPnP RANSAC.

    python benchmarks/pnp.py [--quick] [--poses N] [--seed S]

Inputs: every built-in object (``hccepose.synth.objects``) at random poses, rendered with ``render_object`` straight
into a 128 x 128 crop (``square_crop`` of the projected-vertex box, scale 1.5, ``crop_camera``), with
``crop_pixel_grid`` giving each crop pixel's image point in a 640 x 480 LM-like camera. The exact front/back maps
are then corrupted by a FIXED noise model (``NOISE``, chosen before any strategy was compared), in this order:

1. Wrong pixels along the mask border: pixels within ``border_px`` of the silhouette edge (inside or outside)
   flip membership of the predicted mask with probability ``border_flip``; a pixel that joins the mask takes
   the coordinates of its nearest true mask pixel (what a smooth decoder extrapolates).
2. Per-level code errors: the coordinates are normalised with models_info's box, HCCE-encoded (8 levels,
   ``hccepose.core.codec``), and level l of each axis of each surface is mispredicted (code c -> 1 - c, i.e. its
   bit flips) with probability ``code_flip_finest * 2 ** (l - 8)``: finest level 10 %, coarsest 0.08 %.
   Decoding (sub-bin) turns a flip at level l into the mirror jump of HCCE at that scale.
3. Gaussian coordinate noise, sigma = ``gauss_frac`` (2 %) of the diameter, per coordinate and surface.
4. Gross outliers: a fraction ``outlier_frac`` (10 %) of the predicted mask pixels get front and back points
   drawn uniformly in the model's bounding box.

Every solver sees the same corrupted maps. Metrics: ADD (asymmetric) / ADD-S (symmetric, cKDTree on the
model vertices) recall below 0.1 diameter; rotation/translation errors (for symmetric objects, against the
symmetric equivalent of the GT closest in rotation); a failed solve counts as wrong with infinite error.
Timing: wall time of each call (``solve_pose`` from the maps; for the baseline the mask gather plus
``cv2.solvePnPRansac`` with EPnP, 150 iterations, 2 px, OpenCV's default confidence 0.99, on the front
points), with OpenCV, BLAS and numba on one thread, after a warm-up. Prints one JSON object.

Measured 2026-12-13 (``python benchmarks/pnp.py``, 4 objects x 100 poses, median 3,798 mask pixels, 2-core
machine shared with other jobs, load ~3): ADD(-S) recall f 0.912, b 0.927, bf 0.932, bfu 0.950, OpenCV EPnP
(front) 0.922; median ms f 4.0, b 3.5, bf 4.4, bfu 6.6, OpenCV 21.5. With ``--seed 1``: f 0.920, b 0.925,
bf 0.945, bfu 0.968, OpenCV 0.927 (bfu 9.1 ms vs OpenCV 27.1 ms under heavier load).

Measured 2026-12-14 with the object-space refinement (the default since then; ``bfu_image_error`` is the full
method refined on the reprojection error, as before), idle machine: recall f 0.922, b 0.927, bf 0.932,
bfu 0.960, bfu_image_error 0.950, OpenCV 0.922; median signed depth error bfu +1.7 mm, bfu_image_error
+2.4 mm, OpenCV +3.4 mm; median ms bfu 5.1, bfu_image_error 4.8, OpenCV 16.5. ``--seed 1``: bfu 0.970,
bfu_image_error 0.968, depth error +0.8 / +1.7 mm.
"""

from __future__ import annotations

import os

if __name__ == "__main__":  # one thread everywhere, set before numpy loads (not when imported by a test)
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from scipy import ndimage  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from hccepose.core import codec  # noqa: E402
from hccepose.core.geometry import crop_camera, crop_pixel_grid, project, square_crop, symmetry_transforms  # noqa: E402
from hccepose.pnp import STRATEGIES, solve_pose  # noqa: E402
from hccepose.render import render_object  # noqa: E402

K_IMAGE = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
IMAGE_WH = (640, 480)
CROP = 128
LEVELS = 8
NOISE = {
    "border_px": 2,
    "border_flip": 0.3,
    "code_flip_finest": 0.10,
    "gauss_frac": 0.02,
    "outlier_frac": 0.10,
}
ITERATIONS = 150
THRESHOLD_PX = 2.0
MAX_EVAL_VERTICES = 2000


def random_pose(diameter: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Uniform rotation; depth so that the diameter spans 100-250 px; centre projected inside the image."""
    R = Rotation.random(random_state=rng).as_matrix()
    f = K_IMAGE[0, 0]
    z = f * diameter / rng.uniform(100.0, 250.0)
    u = rng.uniform(160.0, IMAGE_WH[0] - 160.0)
    v = rng.uniform(120.0, IMAGE_WH[1] - 120.0)
    xy = (np.array([u, v]) - K_IMAGE[:2, 2]) / np.diag(K_IMAGE)[:2] * z
    return R, np.array([xy[0], xy[1], z])


def render_crop(mesh, R, t):
    """Exact 128x128 crop maps and the image point of every crop pixel."""
    uv = project(K_IMAGE, R, t, mesh.vertices)
    lo, hi = uv.min(0), uv.max(0)
    crop = square_crop([lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]])
    r = render_object(mesh, crop_camera(K_IMAGE, crop, CROP), R, t, CROP, CROP)
    return r.mask, r.front_xyz.astype(np.float64), r.back_xyz.astype(np.float64), crop_pixel_grid(crop, CROP)


def corrupt(mask, front, back, info, rng: np.random.Generator):
    """Apply NOISE (see the module docstring) -> predicted mask, front, back."""
    r = NOISE["border_px"]
    st = np.ones((2 * r + 1, 2 * r + 1), bool)
    band = ndimage.binary_dilation(mask, st) & ~ndimage.binary_erosion(mask, st)
    pred = mask ^ (band & (rng.random(mask.shape) < NOISE["border_flip"]))
    _, (ii, jj) = ndimage.distance_transform_edt(~mask, return_indices=True)
    front, back = front[ii, jj], back[ii, jj]  # nearest true mask pixel's coordinates (identity inside)
    surfaces = []
    p_level = NOISE["code_flip_finest"] * 2.0 ** (np.arange(1, LEVELS + 1) - LEVELS)
    for xyz in (front, back):
        codes = codec.encode(np.clip(codec.normalise(xyz, info), 0.0, 1.0), "hcce", LEVELS)
        codes = codes.reshape(*codes.shape[:-1], 3, LEVELS)
        flip = rng.random(codes.shape) < p_level
        codes = np.where(flip, 1.0 - codes, codes).reshape(*codes.shape[:-2], 3 * LEVELS)
        xyz = codec.denormalise(codec.decode(codes, "hcce", LEVELS), info)
        surfaces.append(xyz + rng.normal(0.0, NOISE["gauss_frac"] * info.diameter, xyz.shape))
    front, back = surfaces
    bad = pred & (rng.random(mask.shape) < NOISE["outlier_frac"])
    lo, size = np.asarray(info.min_xyz), np.asarray(info.size_xyz)
    for xyz in (front, back):
        xyz[bad] = lo + size * rng.random((int(bad.sum()), 3))
    return pred, front, back


def baseline(mask, front, uv, K):
    """cv2.solvePnPRansac, EPnP, on the front points -> (R, t) or None."""
    obj = np.ascontiguousarray(front[mask])
    img = np.ascontiguousarray(uv[mask])
    if len(obj) < 6:
        return None
    ok, rvec, tvec, _ = cv2.solvePnPRansac(
        obj, img, K, None, iterationsCount=ITERATIONS, reprojectionError=THRESHOLD_PX, flags=cv2.SOLVEPNP_EPNP
    )
    if not ok:
        return None
    return cv2.Rodrigues(rvec)[0], tvec.ravel()


def pose_errors(R, t, R_gt, t_gt, pts, diameter, symmetric, sym):
    """(correct under ADD/ADD-S < 0.1 d, rotation error deg, translation error mm, depth error z - z_gt mm)."""
    if R is None:
        return False, np.inf, np.inf, np.nan
    est = pts @ R.T + t
    gt = pts @ R_gt.T + t_gt
    if symmetric:
        err = cKDTree(est).query(gt, k=1)[0].mean()
    else:
        err = np.linalg.norm(est - gt, axis=1).mean()
    Rs = np.stack([R_gt @ rs for rs, _ in sym])
    ts = np.stack([R_gt @ tsym + t_gt for _, tsym in sym])
    cos = (np.einsum("ij,nij->n", R, Rs) - 1.0) / 2.0
    best = int(np.argmax(cos))
    rot = float(np.degrees(np.arccos(np.clip(cos[best], -1.0, 1.0))))
    return bool(err < 0.1 * diameter), rot, float(np.linalg.norm(t - ts[best])), float(t[2] - t_gt[2])


def summarise(rows: list[tuple[bool, float, float, float, float]]) -> dict:
    ok, rot, tr, dz, ms = (np.array(c, dtype=np.float64) for c in zip(*rows))
    return {
        "add_s_recall_0.1d": float(ok.mean()),
        "median_rot_err_deg": float(np.median(rot)),
        "median_trans_err_mm": float(np.median(tr)),
        "median_depth_err_mm": float(np.nanmedian(dz)),  # signed: > 0 is too far
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few poses (under a minute)")
    ap.add_argument("--poses", type=int, default=None, help="poses per object (default 100, quick 12)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    from hccepose.synth.objects import BUILTIN_OBJECTS, builtin_object

    cv2.setNumThreads(1)
    n_poses = args.poses or (12 if args.quick else 100)
    names = sorted(BUILTIN_OBJECTS)
    # bfu_image_error: the full method refined on the reprojection error instead of the object-space error
    methods = [*STRATEGIES, "bfu_image_error", "opencv_epnp_front"]
    rows: dict[str, list] = {m: [] for m in methods}
    per_obj: dict[str, dict[str, list]] = {m: {} for m in methods}
    pixels = []
    rng = np.random.default_rng(args.seed)
    warm = False
    for name in names:
        mesh, info = builtin_object(name)
        sel = np.random.default_rng(0).permutation(len(mesh.vertices))[:MAX_EVAL_VERTICES]
        pts = mesh.vertices[sel]
        sym = symmetry_transforms(info)
        for _ in range(n_poses):
            R_gt, t_gt = random_pose(info.diameter, rng)
            mask, front, back, uv = render_crop(mesh, R_gt, t_gt)
            if mask.sum() < 50:
                continue
            pm, pf, pb = corrupt(mask, front, back, info, rng)
            pixels.append(int(pm.sum()))
            seed = int(rng.integers(2**31))
            if not warm:  # compile / warm caches outside the timed calls
                for s in STRATEGIES:
                    solve_pose(pm, pf, pb, uv, K_IMAGE, strategy=s, rng=seed)
                baseline(pm, pf, uv, K_IMAGE)
                warm = True
            for m in methods:
                t0 = time.perf_counter()
                if m == "opencv_epnp_front":
                    est = baseline(pm, pf, uv, K_IMAGE)
                else:
                    strategy, error = ("bfu", "image") if m == "bfu_image_error" else (m, "object")
                    res = solve_pose(pm, pf, pb, uv, K_IMAGE, strategy, ITERATIONS, THRESHOLD_PX, rng=seed,
                                     refine_error=error)
                    est = (res.R, res.t) if res.success else None
                ms = (time.perf_counter() - t0) * 1e3
                R_e, t_e = est or (None, None)
                ok, rot, tr, dz = pose_errors(R_e, t_e, R_gt, t_gt, pts, info.diameter, info.is_symmetric, sym)
                rows[m].append((ok, rot, tr, dz, ms))
                per_obj[m].setdefault(name, []).append(ok)
    out = {}
    for m in methods:
        out[m] = summarise(rows[m])
        out[m]["recall_by_object"] = {k: float(np.mean(v)) for k, v in per_obj[m].items()}
        out[m]["success_rate"] = float(np.mean([np.isfinite(r[1]) for r in rows[m]]))
    out["config"] = {
        "objects": {n: ("symmetric" if builtin_object(n)[1].is_symmetric else "asymmetric") for n in names},
        "poses_per_object": n_poses,
        "instances": len(rows["bfu"]),
        "seed": args.seed,
        "crop": CROP,
        "image_wh": IMAGE_WH,
        "apparent_diameter_px": [100, 250],
        "iterations": ITERATIONS,
        "threshold_px": THRESHOLD_PX,
        "noise": NOISE,
        "median_mask_pixels": float(np.median(pixels)),
        "baseline": "cv2.solvePnPRansac SOLVEPNP_EPNP, 150 iterations, 2 px, confidence 0.99, front points",
        "threads": "cv2.setNumThreads(1), OMP/OPENBLAS/MKL/NUMBA_NUM_THREADS=1",
        "bfu_over_baseline_median_ms": out["bfu"]["median_ms"] / out["opencv_epnp_front"]["median_ms"],
    }
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
