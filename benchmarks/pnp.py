"""Benchmark of the constrained RANSAC-PnP strategies (f, b, bf, bfu) against a simpler peer and OpenCV's EPnP.

    python benchmarks/pnp.py [--quick] [--poses N] [--seed S] [--thresholds 1.5,2,4] [--outliers 0.1]
                             [--mask-pixels N] [--methods f,b,bf,bfu,bfu_count,peer,opencv_epnp_front]

Methods (``METHODS``): our strategies with the default (marginalised) scoring; ``bfu_count``, the first
round's scoring (inlier count at the threshold, least squares on the inliers); ``peer``, one 3D point per mask
pixel cycling by mask index through the front point, the back point and 9 interior points (a = 0.1 ... 0.9)
and one ``cv2.solvePnPRansac`` (EPnP, 150 iterations, confidence 0.99, early exit); ``opencv_epnp_front``, the
same on the front points. Each at every ``--thresholds`` value. ``--outliers`` sets the gross-outlier share
(10 / 30 / 50 %), ``--mask-pixels`` the crop size so that masks have about that many pixels (500 / 2k / 8k /
16k). Per threshold per method: ``add_s_recall_0.1d``, ``median_rot_err_deg``, ``median_trans_err_mm``,
``median_ms``, ``p90_ms``, ``median_cpu_ms`` (the thread's CPU time), and for ours the confidence's ROC AUC for
"ADD(-S) < 0.1 d" (None when every pose is right), wrong poses reported as success and right poses reported as
failure; ``confidence_pooled``: the AUC over all our poses; ``degenerate``: the catalogue of inputs without a
pose (4 / 5 pixels, random, collinear, identical, NaN points, one image row) and how many gave success=True.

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
symmetric equivalent of the GT closest in rotation); a failed solve (success=False) counts as wrong with
infinite error. Timing: wall and CPU time of each call (``solve_pose`` from the maps; for OpenCV the mask gather
plus ``cv2.solvePnPRansac``), with OpenCV, BLAS and numba on one thread, after a warm-up. Prints one JSON object.

The figures below up to 2026-12-14 are of the first round (now ``bfu_count``), before the peer was measured.

Measured 2026-12-13 (``python benchmarks/pnp.py``, 4 objects x 100 poses, median 3,798 mask pixels, 2-core
machine shared with other jobs, load ~3): ADD(-S) recall f 0.912, b 0.927, bf 0.932, bfu 0.950, OpenCV EPnP
(front) 0.922; median ms f 4.0, b 3.5, bf 4.4, bfu 6.6, OpenCV 21.5. With ``--seed 1``: f 0.920, b 0.925,
bf 0.945, bfu 0.968, OpenCV 0.927 (bfu 9.1 ms vs OpenCV 27.1 ms under heavier load).

Measured 2026-12-14 with the object-space refinement (the default since then; ``bfu_image_error`` is the full
method refined on the reprojection error, as before), idle machine: recall f 0.922, b 0.927, bf 0.932,
bfu 0.960, bfu_image_error 0.950, OpenCV 0.922; median signed depth error bfu +1.7 mm, bfu_image_error
+2.4 mm, OpenCV +3.4 mm; median ms bfu 5.1, bfu_image_error 4.8, OpenCV 16.5. ``--seed 1``: bfu 0.970,
bfu_image_error 0.968, depth error +0.8 / +1.7 mm.

Measured 2026-12-16, second round (``python benchmarks/pnp.py --seed 0`` / ``--seed 1``, 300 cases, median 3,820
/ 3,797 mask pixels, 2-core machine at load 5-16): ADD(-S) recall at 1.5 / 2 / 4 px bfu 0.997 / 1.000 / 1.000
(1.000 / 1.000 / 1.000; f, b, bf 1.000 too); bfu_count 0.930 / 0.963 / 1.000 (0.943 / 0.957 / 1.000); peer
0.967 / 0.977 / 0.997 (0.970 / 0.977 / 0.993). Median rotation error bfu 0.22 / 0.17 / 0.14 deg, peer 1.71 /
1.62 / 1.11; median CPU ms at 2 px bfu 6.6 (7.0), peer 17.5 (18.2): bfu / peer 0.38 (0.38), at 4 px 0.48
(0.46). Confidence pooled over our methods: AUC 0.91 (0.88), 33 (30) wrong poses of 4,500, near misses at
0.1-0.3 d, nearly all from f/b/bf/bfu_count. Degenerate catalogue: 0 of 11 success. ``--outliers 0.5``
(100 cases, 2 px): bfu 1.000, peer 0.810. ``--mask-pixels 500`` (60 cases): bfu 0.967, bfu_count 0.983, peer
0.950; the noise model's border pixels (which copy their nearest true pixel's coordinates) pull the robust
fit about 6 mm towards the camera (-0.3 mm without the border flips). Before the inlier refinement was added
beside the robust one (same day): ``--mask-pixels 2000 / 8000 / 16000`` bfu 1.000 / 1.000 / 1.000, peer
0.967 / 0.983 / 1.000, bfu / peer CPU 0.45 / 0.33 / 0.30; ``--outliers 0.3`` bfu 1.000, peer 0.940.

Measured 2026-12-16, third round (``python benchmarks/pnp.py --seed 0`` / ``--seed 1``, 2-core machine at load
11-13; the numba LM loop, the exact nearest-neighbour sweep for d_bar, the confidence's pose-spread factor, the
adaptive stop off by default): ADD(-S) recall at 1.5 / 2 / 4 px bfu 0.997 / 0.997 / 1.000 (1.000 / 1.000 /
1.000), bfu_count 0.930 / 0.963 / 1.000 (0.943 / 0.957 / 1.000), peer 0.967 / 0.977 / 0.997 (0.970 / 0.977 /
0.993). Median CPU ms bfu 4.75 / 4.70 / 4.73 (4.77 / 4.82 / 4.87), peer 18.3 / 18.4 / 15.0 (18.2 / 18.3 / 15.9):
bfu / peer 0.260 / 0.255 / 0.315 (0.262 / 0.264 / 0.306). Confidence pooled: AUC 0.941 (0.906), 34 (30) wrong
poses of 4,500; degenerate catalogue 0 of 11 success.

Measured 2026-12-16, the confidence's refit term m (``python benchmarks/pnp.py --seed 0`` / ``--seed 1``, a
2-core machine beside one training process; the refit's size chosen on seeds 2 and 3): recall unchanged;
confidence pooled AUC 0.995 (0.992), 0.941 (0.906) without m in the same session; bfu_count's per-threshold AUC
at 1.5 / 2 px 0.962 / 0.969 (0.934 / 0.960); median CPU ms at 2 px bfu 4.64 (4.61) against 4.10 without m, peer
16.8 (17.0): bfu / peer 0.277 (0.272), at 4 px 0.321 (0.308); degenerate catalogue 0 of 11 success.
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
from scipy.stats import rankdata  # noqa: E402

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


def render_crop(mesh, R, t, size: int = CROP):
    """Exact size x size crop maps and the image point of every crop pixel."""
    uv = project(K_IMAGE, R, t, mesh.vertices)
    lo, hi = uv.min(0), uv.max(0)
    crop = square_crop([lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]])
    r = render_object(mesh, crop_camera(K_IMAGE, crop, size), R, t, size, size)
    return r.mask, r.front_xyz.astype(np.float64), r.back_xyz.astype(np.float64), crop_pixel_grid(crop, size)


def corrupt(mask, front, back, info, rng: np.random.Generator, outlier_frac: float = NOISE["outlier_frac"]):
    """Apply NOISE (see the module docstring; ``outlier_frac`` replaces its gross-outlier share) -> predicted
    mask, front, back."""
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
    bad = pred & (rng.random(mask.shape) < outlier_frac)
    lo, size = np.asarray(info.min_xyz), np.asarray(info.size_xyz)
    for xyz in (front, back):
        xyz[bad] = lo + size * rng.random((int(bad.sum()), 3))
    return pred, front, back


def peer_points(front: np.ndarray, back: np.ndarray) -> np.ndarray:
    """One 3D point per mask pixel, cycling by mask index through the front point, the back point and the nine
    interior points a = 0.1 ... 0.9 (q_f a + q_b (1 - a)): the simpler peer solver's correspondences."""
    cycle = np.r_[1.0, 0.0, np.arange(1, 10) / 10.0]
    a = cycle[np.arange(len(front)) % len(cycle)][:, None]
    return front * a + back * (1.0 - a)


def opencv_ransac(obj, img, K, threshold_px):
    """cv2.solvePnPRansac, EPnP, ITERATIONS hypotheses, confidence 0.99 -> (R, t) or None."""
    obj, img = np.ascontiguousarray(obj), np.ascontiguousarray(img)
    if len(obj) < 6:
        return None
    ok, rvec, tvec, _ = cv2.solvePnPRansac(obj, img, K, None, iterationsCount=ITERATIONS,
                                           reprojectionError=threshold_px, confidence=0.99, flags=cv2.SOLVEPNP_EPNP)
    if not ok:
        return None
    return cv2.Rodrigues(rvec)[0], tvec.ravel()


def baseline(mask, front, back, uv, K, threshold_px, points="peer"):
    """OpenCV's EPnP RANSAC on the mask pixels: ``points="peer"`` one point per pixel (:func:`peer_points`),
    ``"front"`` the front points."""
    f = front[mask]
    obj = peer_points(f, back[mask]) if points == "peer" else f
    return opencv_ransac(obj, uv[mask], K, threshold_px)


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


def roc_auc(score: np.ndarray, positive: np.ndarray) -> float | None:
    """Area under the ROC curve of ``score`` for ``positive`` (Mann-Whitney, ties count half); None when a class
    is empty."""
    score, positive = np.asarray(score, np.float64), np.asarray(positive, bool)
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if n_pos == 0 or n_neg == 0:
        return None
    ranks = rankdata(score)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def summarise(rows: list[dict]) -> dict:
    ok = np.array([r["ok"] for r in rows], bool)
    col = {k: np.array([r[k] for r in rows], np.float64) for k in ("rot", "tr", "dz", "ms", "cpu_ms")}
    out = {
        "add_s_recall_0.1d": float(ok.mean()),
        "median_rot_err_deg": float(np.median(col["rot"])),
        "median_trans_err_mm": float(np.median(col["tr"])),
        "median_depth_err_mm": float(np.nanmedian(col["dz"])) if np.isfinite(col["dz"]).any() else None,
        "median_ms": float(np.median(col["ms"])),
        "p90_ms": float(np.percentile(col["ms"], 90)),
        "median_cpu_ms": float(np.median(col["cpu_ms"])),
        "success_rate": float(np.mean([r["success"] for r in rows])),
    }
    if "confidence" in rows[0]:
        conf = np.array([r["confidence"] for r in rows], np.float64)
        succ = np.array([r["success"] for r in rows], bool)
        pose_ok = np.array([r["pose_ok"] for r in rows], bool)
        out["confidence_roc_auc"] = roc_auc(conf, pose_ok)
        out["wrong_poses"] = int((~pose_ok).sum())
        out["wrong_reported_as_success"] = int((succ & ~pose_ok).sum())
        out["right_reported_as_failure"] = int((~succ & pose_ok).sum())
    return out


#: The methods: our strategies (the default scoring), ``bfu_count`` (the first round: hard inlier count at the
#: threshold and least squares on the inliers), ``peer`` (one point per pixel, OpenCV EPnP RANSAC) and
#: ``opencv_epnp_front`` (front points, OpenCV EPnP RANSAC).
METHODS = (*STRATEGIES, "bfu_count", "peer", "opencv_epnp_front")


def run_method(method: str, pm, pf, pb, uv, threshold_px: float, seed: int):
    """One solve -> (R, t) or None, and the PnP result (None for the OpenCV methods)."""
    if method in ("peer", "opencv_epnp_front"):
        return baseline(pm, pf, pb, uv, K_IMAGE, threshold_px, "peer" if method == "peer" else "front"), None
    strategy, scoring = ("bfu", "count") if method == "bfu_count" else (method, "marginal")
    res = solve_pose(pm, pf, pb, uv, K_IMAGE, strategy, ITERATIONS, threshold_px, rng=seed, scoring=scoring)
    return ((res.R, res.t) if res.success else None), res


def degenerate_catalogue(rng: np.random.Generator) -> dict:
    """Inputs with no pose to find -> how many of each give success=True (the target: none)."""
    n = 64
    u, v = np.meshgrid(np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64))
    uv = np.stack([200 + u, 150 + v], axis=-1)
    full = np.ones((n, n), bool)
    box = np.array([40.0, 25.0, 15.0])
    cases = {}
    for k in (4, 5):
        m = np.zeros((n, n), bool)
        m.flat[rng.choice(n * n, k, replace=False)] = True
        pts = rng.uniform(-box, box, (n, n, 3))
        cases[f"{k}_pixels"] = (m, pts, pts + 1.0)
    for i in range(5):
        cases[f"random_points_{i}"] = (full, rng.uniform(-box, box, (n, n, 3)), rng.uniform(-box, box, (n, n, 3)))
    line = np.zeros((n, n, 3))
    line[..., 0] = np.linspace(-40, 40, n * n).reshape(n, n)
    cases["collinear_points"] = (full, line, line.copy())
    cases["identical_points"] = (full, np.full((n, n, 3), 5.0), np.full((n, n, 3), 5.0))
    cases["nan_points"] = (full, np.full((n, n, 3), np.nan), np.full((n, n, 3), np.nan))
    row = np.zeros((n, n), bool)
    row[n // 2] = True
    cases["one_image_row"] = (row, rng.uniform(-box, box, (n, n, 3)), rng.uniform(-box, box, (n, n, 3)))
    out = {}
    for name, (m, f, b) in cases.items():
        res = solve_pose(m, f, b, uv, K_IMAGE, rng=0)
        out[name] = {"success": bool(res.success), "confidence": float(res.confidence), "reason": res.reason}
    out["wrong_reported_as_success"] = sum(r["success"] for r in out.values())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few poses (under a minute)")
    ap.add_argument("--poses", type=int, default=None, help="poses per object (default 75, quick 12)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--thresholds", default="1.5,2,4", help="RANSAC thresholds in image pixels, comma-separated")
    ap.add_argument("--outliers", type=float, default=NOISE["outlier_frac"],
                    help="share of gross-outlier pixels (the noise model's 0.1; try 0.3, 0.5)")
    ap.add_argument("--mask-pixels", type=int, default=None,
                    help="aim at about this many mask pixels (500 / 2000 / 8000 / 16000) by the crop size; "
                         "default the 128 px crop (about 3,800)")
    ap.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated subset of {METHODS}")
    args = ap.parse_args(argv)
    from hccepose.synth.objects import BUILTIN_OBJECTS, builtin_object

    cv2.setNumThreads(1)
    n_poses = args.poses or (12 if args.quick else 75)
    thresholds = [float(x) for x in args.thresholds.split(",")]
    methods = args.methods.split(",")
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        ap.error(f"unknown methods {unknown}; choose from {METHODS}")
    if not 0.0 <= args.outliers < 1.0:
        ap.error(f"--outliers must be in [0, 1), got {args.outliers}")
    crop = CROP if args.mask_pixels is None else max(16, int(round(CROP * np.sqrt(args.mask_pixels / 3800.0))))
    names = sorted(BUILTIN_OBJECTS)
    rows: dict[str, dict[float, list]] = {m: {th: [] for th in thresholds} for m in methods}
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
            mask, front, back, uv = render_crop(mesh, R_gt, t_gt, crop)
            if mask.sum() < 50 * (crop / CROP) ** 2:
                continue
            pm, pf, pb = corrupt(mask, front, back, info, rng, args.outliers)
            pixels.append(int(pm.sum()))
            seed = int(rng.integers(2**31))
            if not warm:  # compile / warm caches outside the timed calls
                for m in methods:
                    run_method(m, pm, pf, pb, uv, thresholds[0], seed)
                warm = True
            for th in thresholds:
                for m in methods:
                    t0, c0 = time.perf_counter(), time.thread_time()
                    est, res = run_method(m, pm, pf, pb, uv, th, seed)
                    c1, t1 = time.thread_time(), time.perf_counter()
                    R_e, t_e = est or (None, None)
                    ok, rot, tr, dz = pose_errors(R_e, t_e, R_gt, t_gt, pts, info.diameter, info.is_symmetric, sym)
                    row = {"ok": ok, "rot": rot, "tr": tr, "dz": dz, "ms": (t1 - t0) * 1e3,
                           "cpu_ms": (c1 - c0) * 1e3, "success": est is not None, "object": name}
                    if res is not None:  # was the pose right, reported or not (a low-confidence one has R, t)
                        row["confidence"] = res.confidence
                        row["pose_ok"] = ok if res.success or not np.isfinite(res.R).all() else pose_errors(
                            res.R, res.t, R_gt, t_gt, pts, info.diameter, info.is_symmetric, sym)[0]
                    rows[m][th].append(row)
    out: dict = {}
    for th in thresholds:
        key = f"{th:g}px"
        out[key] = {}
        for m in methods:
            out[key][m] = summarise(rows[m][th])
            out[key][m]["recall_by_object"] = {
                n: float(np.mean([r["ok"] for r in rows[m][th] if r["object"] == n])) for n in names}
        if "bfu" in methods and "peer" in methods:
            ratio = out[key]["bfu"]["median_cpu_ms"] / out[key]["peer"]["median_cpu_ms"]
            out[key]["bfu_over_peer_median_cpu_ms"] = ratio
    # the confidence over every pose our solver returned (all its methods and thresholds): our default rarely
    # fails, so the wrong poses here come mostly from f / b and the first round's scoring
    pooled = [r for m in methods for th in thresholds for r in rows[m][th] if "confidence" in r]
    if pooled:
        out["confidence_pooled"] = {
            "roc_auc": roc_auc([r["confidence"] for r in pooled], [r["pose_ok"] for r in pooled]),
            "poses": len(pooled), "wrong_poses": int(sum(not r["pose_ok"] for r in pooled)),
            "wrong_reported_as_success": int(sum(r["success"] and not r["pose_ok"] for r in pooled)),
            "right_reported_as_failure": int(sum(r["pose_ok"] and not r["success"] for r in pooled)),
        }
    out["degenerate"] = degenerate_catalogue(np.random.default_rng(args.seed))
    out["config"] = {
        "objects": {n: ("symmetric" if builtin_object(n)[1].is_symmetric else "asymmetric") for n in names},
        "poses_per_object": n_poses,
        "instances": len(pixels),
        "seed": args.seed,
        "crop": crop,
        "image_wh": IMAGE_WH,
        "apparent_diameter_px": [100, 250],
        "iterations": ITERATIONS,
        "thresholds_px": thresholds,
        "noise": {**NOISE, "outlier_frac": args.outliers},
        "median_mask_pixels": float(np.median(pixels)),
        "peer": "one point per pixel (front, back, a = 0.1..0.9 by mask index), cv2.solvePnPRansac SOLVEPNP_EPNP, "
                "150 iterations, confidence 0.99",
        "threads": "cv2.setNumThreads(1), OMP/OPENBLAS/MKL/NUMBA_NUM_THREADS=1; cpu_ms is the thread's CPU time",
    }
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
