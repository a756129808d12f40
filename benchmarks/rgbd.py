"""Benchmark of the RGB-D path (hccepose.rgbd) against the RGB pose it starts from, measured in the same run.

    python benchmarks/rgbd.py [--poses N] [--seed S]                    # part A only (a minute)
    python benchmarks/rgbd.py --demo /tmp/demo_s0 --out /tmp/rgbd_bench   # and part B (the demo's network)

Part A (no network): every built-in object at ``--poses`` random poses, rendered into a 128 x 128 crop of a
640 x 480 camera, its exact front/back maps corrupted by a fixed model of network error (chosen before any
measurement: a per-instance scale bias U(0.97, 1.03), which moves the RGB pose along the line of sight,
Gaussian noise 2 % of the diameter, 5 % gross outliers in the model box). The depth image is the object over a
plane 150 mm behind it, exact ("perfect") and through ``synth.sensor.apply_sensor`` ("sensor"). Per case: the RGB
PnP (``pnp.solve_pose``, the baseline) and ``rgbd.solve_pose_rgbd`` with ICP: median translation / rotation
error, ADD recall at 0.1 d, and the median ms (wall) and CPU ms (the thread's) of each on one thread (numpy, numba,
BLAS): the depth path's ms are its extra time per object over the RGB pose.

Part B (``--demo DIR``: a finished ``hccepose demo`` folder, read only): the demo's network (``DIR/run/last.pt``)
on its test split, boxes from the demo's detections (``DIR/detections/test.json``) or with ``--gt-boxes``.
``OUT/dataset_sensor`` is the test split with every depth image replaced by the sensor model's (rgb, masks and
scene files linked or copied; the sensor's random stream as synth's: SeedSequence([seed, scene, image, 7]),
with the demo's test seed 10000). There it predicts RGB and RGB-D and evaluates both (BOP19 AR, ADD(-S)); on the
demo's own (perfect) depth it predicts RGB-D and reports the translation error median against the GT. Prints one
JSON object.
"""

from __future__ import annotations

import os

if __name__ == "__main__":  # one thread everywhere, set before numpy loads
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[_var] = "1"

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from hccepose.core.geometry import crop_camera, crop_pixel_grid, square_crop
from hccepose.model.checkpoint_files import LAST_CHECKPOINT
from hccepose.pnp import solve_pose
from hccepose.render import render_object
from hccepose.rgbd import ModelSurface, solve_pose_rgbd
from hccepose.synth.objects import BUILTIN_OBJECTS, builtin_object
from hccepose.synth.sensor import apply_sensor

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
W, H, CROP = 640, 480, 128
NOISE = {"scale_bias": 0.03, "gauss_frac": 0.02, "outlier_frac": 0.05}


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _add(R, t, R_gt, t_gt, vertices) -> float:
    return float(np.mean(np.linalg.norm((vertices @ R.T + t) - (vertices @ R_gt.T + t_gt), axis=1)))


def _rot_deg(R, R_gt) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R.T @ R_gt) - 1) / 2, -1, 1))))


def part_a(poses: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    rows = {k: [] for k in ("rgb", "perfect", "sensor")}
    ms = {k: [] for k in rows}
    cpu = {k: [] for k in rows}
    fallbacks = {"perfect": 0, "sensor": 0}
    for name in BUILTIN_OBJECTS:
        mesh, info = builtin_object(name)
        surface = ModelSurface.from_mesh(mesh)
        d = info.diameter
        for _ in range(poses):
            R = _random_rotation(rng)
            t = np.array([rng.uniform(-80, 80), rng.uniform(-60, 60), rng.uniform(500, 1100)])
            full = render_object(mesh, K, R, t, W, H)
            if full.mask.sum() < 200:
                continue
            ys, xs = np.nonzero(full.mask)
            crop = square_crop([xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1])
            r = render_object(mesh, crop_camera(K, crop, CROP), R, t, CROP, CROP)
            mask = r.mask
            s = 1 + rng.uniform(-NOISE["scale_bias"], NOISE["scale_bias"])
            front = r.front_xyz * s + rng.normal(0, NOISE["gauss_frac"] * d, r.front_xyz.shape)
            back = r.back_xyz * s + rng.normal(0, NOISE["gauss_frac"] * d, r.back_xyz.shape)
            bad = mask & (rng.random(mask.shape) < NOISE["outlier_frac"])
            lo, hi = info.min_xyz, info.min_xyz + info.size_xyz
            front[bad] = rng.uniform(lo, hi, (bad.sum(), 3))
            back[bad] = rng.uniform(lo, hi, (bad.sum(), 3))
            uv = crop_pixel_grid(crop, CROP)
            t0, c0 = time.perf_counter(), time.thread_time()
            pnp = solve_pose(mask, front, back, uv, K, rng=0)
            ms["rgb"].append((time.perf_counter() - t0) * 1e3)
            cpu["rgb"].append((time.thread_time() - c0) * 1e3)
            rows["rgb"].append((pnp.R, pnp.t) if pnp.success else None)
            plane = np.full((H, W), t[2] + 150.0)
            perfect = np.where(full.mask, full.front_depth, plane)
            grey = np.where(full.mask[..., None], 120, 90).astype(np.uint8).repeat(3, axis=2)
            sensor = apply_sensor(perfect, grey, K, np.random.default_rng(int(rng.integers(1 << 31))),
                                  depth_scale=0.1)
            for key, depth in (("perfect", perfect), ("sensor", sensor)):
                t0, c0 = time.perf_counter(), time.thread_time()
                res = solve_pose_rgbd(mask, front, uv, K, depth, d, pnp.R, pnp.t, pnp.success, 2.0, surface, rng=0)
                ms[key].append((time.perf_counter() - t0) * 1e3)
                cpu[key].append((time.thread_time() - c0) * 1e3)
                fallbacks[key] += res.modality != "rgbd"
                rows[key].append((res.R, res.t) if res.success else None)
            rows.setdefault("gt", []).append((R, t, mesh.vertices, d, info.is_symmetric))
    out = {"instances": len(rows["gt"]), "noise": NOISE, "fallbacks": fallbacks}
    for key in ("rgb", "perfect", "sensor"):
        te, re, ok = [], [], []
        for est, (R, t, v, d, _) in zip(rows[key], rows["gt"]):
            if est is None:
                te.append(np.inf), re.append(np.inf), ok.append(False)
                continue
            te.append(float(np.linalg.norm(est[1] - t)))
            re.append(_rot_deg(est[0], R))
            ok.append(_add(est[0], est[1], R, t, v) < 0.1 * d)  # ADD (symmetric objects count as asymmetric here)
        out[key] = {"median_trans_err_mm": float(np.median(te)), "median_rot_err_deg": float(np.median(re)),
                    "add_recall_0.1d": float(np.mean(ok)), "median_ms": float(np.median(ms[key])),
                    "p90_ms": float(np.percentile(ms[key], 90)), "median_cpu_ms": float(np.median(cpu[key]))}
    out["load_average_1min"] = os.getloadavg()[0]
    return out


def sensor_copy(src: Path, dst: Path, split: str = "test", seed: int = 10000) -> Path:
    """``dst``: the dataset ``src`` with ``split``'s depth images through the sensor model (the rest linked)."""
    from hccepose.bop import BopDataset, write_depth
    from hccepose.synth.scene_writer import SENSOR_STREAM

    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    for name in ("models", "models_eval", "camera.json", "test_targets_bop19.json", "test_targets_bop24.json"):
        if (src / name).exists():
            (dst / name).symlink_to((src / name).resolve())
    split_src = BopDataset(src).split(split)
    for scene_id in split_src.scene_ids:
        scene = split_src.scene(scene_id)
        out = dst / split / scene.path.name
        out.mkdir(parents=True)
        for item in scene.path.iterdir():
            if item.name != "depth":
                (out / item.name).symlink_to(item.resolve())
        for im_id in scene.image_ids:
            cam = scene.camera(im_id)
            rng = np.random.default_rng(np.random.SeedSequence([seed, scene_id, im_id, SENSOR_STREAM]))
            depth = apply_sensor(scene.read_depth(im_id), scene.read_rgb(im_id), cam.K, rng,
                                 depth_scale=cam.depth_scale)
            write_depth(out / "depth" / f"{im_id:06d}.png", depth, cam.depth_scale)
    return dst


def _trans_errors(dataset: Path, split: str, pred: Path) -> list[float]:
    """Per estimate of the results file: the distance (mm) to the nearest GT translation of its object."""
    from hccepose.bop import BopDataset

    bop = BopDataset(dataset).split(split)
    errs = []
    for line in (pred / "estimates.jsonl").read_text().splitlines():
        r = json.loads(line)
        if not r["success"]:
            continue
        gts = [g.t for g in bop.scene(r["scene_id"]).gt(r["im_id"]) if g.obj_id == r["obj_id"]]
        if gts:
            errs.append(float(min(np.linalg.norm(np.asarray(r["t"]) - g) for g in gts)))
    return errs


def part_b(demo: Path, out: Path, gt_boxes: bool, detections: Path | None = None,
           checkpoint: Path | None = None) -> dict:
    from hccepose.evaluate.api import evaluate_results
    from hccepose.inference.config import PredictConfig
    from hccepose.inference.predict import predict_split

    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    sensor_ds = sensor_copy(demo / "dataset", out / "dataset_sensor")
    copy_s = time.perf_counter() - t0
    ckpt = [checkpoint or demo / "run" / LAST_CHECKPOINT]
    dets = detections or demo / "detections" / "test.json"
    boxes = {"gt_boxes": True} if gt_boxes or not dets.is_file() else {"detections": dets}
    common = {"progress": False, "threads": "1", **boxes}
    result: dict = {"boxes": "gt" if "gt_boxes" in boxes else str(dets), "checkpoint": str(ckpt[0]),
                    "sensor_copy_s": round(copy_s, 1)}

    def scores(ds: Path, pred) -> dict:
        s = evaluate_results(ds, "test", pred.results_csv, progress=False)
        return {"AR": s["bop19"]["AR"], "AR_VSD": s["bop19"].get("AR_VSD"), "AR_MSSD": s["bop19"]["AR_MSSD"],
                "AR_MSPD": s["bop19"]["AR_MSPD"], "add_s_recall_0.1d": s["add_s"]["recall_0.1d"]}

    for name, ds, depth in (("rgb_sensor", sensor_ds, False), ("rgbd_sensor", sensor_ds, True),
                            ("rgbd_perfect", demo / "dataset", True), ("rgb_perfect", demo / "dataset", False)):
        t0 = time.perf_counter()
        pred = predict_split(PredictConfig(dataset=ds, split="test", checkpoints=ckpt, out=out / name, depth=depth,
                                           **common))
        run = json.loads((out / name / "run.json").read_text())
        block = {**scores(ds, pred), "predict_s": round(time.perf_counter() - t0, 1),
                 "pnp_median_ms": pred.timings.get("pnp", {}).get("median_ms"),
                 "depth_median_ms": pred.timings.get("depth", {}).get("median_ms"),
                 "estimates": pred.n_estimates, "depth_fallbacks": run.get("depth_fallbacks")}
        errs = _trans_errors(ds, "test", out / name)
        block["median_trans_err_mm"] = float(np.median(errs)) if errs else None
        result[name] = block
        print(name, json.dumps(block), file=sys.stderr, flush=True)
    result["AR_gain_sensor"] = result["rgbd_sensor"]["AR"] - result["rgb_sensor"]["AR"]
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--poses", type=int, default=10, help="part A: poses per built-in object [10]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--demo", type=Path, help="part B: a finished demo folder (read only)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/rgbd_bench"), help="part B's folder [/tmp/rgbd_bench]")
    ap.add_argument("--gt-boxes", action="store_true", help="part B with GT boxes instead of the demo's detections")
    ap.add_argument("--detections", type=Path, help="part B's boxes [DEMO/detections/test.json]")
    ap.add_argument("--checkpoint", type=Path, help="part B's pose network [DEMO/run/last.pt]")
    ap.add_argument("--skip-a", action="store_true")
    args = ap.parse_args()
    result: dict = {}
    if not args.skip_a:
        result["synthetic"] = part_a(args.poses, args.seed)
        print(json.dumps(result["synthetic"]), file=sys.stderr, flush=True)
    if args.demo is not None:
        result["demo"] = part_b(args.demo, args.out, args.gt_boxes, args.detections, args.checkpoint)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
