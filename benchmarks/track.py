"""The Tracker against the per-frame Estimator (detector on every frame) on the same frames: one JSON object.

Input: a BOP split whose scenes are videos (``hccepose synth --video``: scene_gt for every frame), the pose
checkpoints and the detector. Per scene, in frame (im_id) order, three methods run on the same frames:
``per_frame`` (``Estimator.estimate(frame, K)``: the detector, then the networks, every frame), ``tracker``
(``Tracker.update``) and ``tracker_smooth`` (``--smooth``). Scored per method:

- ``add_s_recall``: the share of GT instances with visib_fract >= 0.1 (BOP's targets) whose best-matching
  estimate of the object (lowest ADD(-S)) is within 0.1 diameter; ``ar``: BOP19 AR of the method's CSV
  (``hccepose.evaluate.evaluate_results``; VSD too unless ``--no-vsd``).
- ``unfollowed``: the share of those targets that no estimate of the object is near (no crop box with IoU >
  0.3 against the target's bbox_visib): instances the method does not follow at all.
- ``jitter_mm`` / ``jitter_deg``: the frame-to-frame change of the pose error (the translation error vector,
  mm; the rotation error, deg) over consecutive frames where the instance was estimated correctly in both;
  ``jitter_ratio``: the tracker's over the per-frame estimator's (the target: <= 0.5).
- ``recovery_frames``: per full occlusion (an instance with visib_fract 0 for one or more frames), the frames
  from its first frame with visib_fract >= 0.5 after it to the first correct estimate (0: at once; the target:
  <= 3); None where it never recovered in the scene.
- ``id_switches`` (trackers): the times a GT instance's matched track id (correct matches) changes.
- ``fps`` / ``median_ms``: frames per second over the scene loop and the median per-frame time. The machine may
  be shared (``load``: os.getloadavg() before and after), so the timings are noisy.

Usage: ``python benchmarks/track.py --dataset DIR [--split test] --checkpoints RUN --detector RUN
[--runtime onnxruntime] [--scenes 0 1] [--no-vsd] [--min-confidence C] [--redetect-every N] [--max-instances N]
[--search-frames N] [--box-margin M] [--min-score S]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hccepose.bop import BopDataset
from hccepose.bop.models_dir import load_models_dir
from hccepose.bop.results import PoseResult, save_results_csv
from hccepose.evaluate import evaluate_results
from hccepose.evaluate.pose_errors import add, adi
from hccepose.inference import Estimator, Tracker, TrackSettings
from hccepose.inference.tracker import box_iou

METHODS = ("per_frame", "tracker", "tracker_smooth")
VISIBLE = 0.1
#: a target no estimate's crop box overlaps by more than this IoU is ``unfollowed``
UNFOLLOWED_IOU = 0.3


def run_method(name: str, estimator: Estimator, frames: list[np.ndarray], K: np.ndarray,
               settings: dict | None = None) -> tuple[list, list]:
    """Per frame the estimates (obj_id, R, t, score, track_id) of one method, and per frame its milliseconds
    (``settings``: TrackSettings fields of the trackers)."""
    tracker = None if name == "per_frame" else \
        Tracker(estimator, K, TrackSettings(smooth=name == "tracker_smooth", **(settings or {})))
    out, ms = [], []
    for frame in frames:
        t0 = time.perf_counter()
        ests = estimator.estimate(frame, K) if tracker is None else tracker.update(frame)
        ms.append((time.perf_counter() - t0) * 1e3)
        out.append([(e.obj_id, e.R, e.t, e.score, e.track_id, e.detection.bbox) for e in ests
                    if e.has_pose and e.success])
    return out, ms


def _error(obj_id, R, t, gt, points, symmetric) -> float:
    f = adi if symmetric[obj_id] else add
    return float(f(R, t, gt.R, gt.t, points[obj_id]))


def score(estimates, gts, infos, points, symmetric, diameters) -> dict:
    """ADD(-S) recall, jitter, recovery and identity switches of one method on one scene (see the docstring)."""
    n_inst = len(gts[0])
    correct = np.zeros((len(gts), n_inst), bool)
    visible = np.array([[g.visib_fract for g in infos[k]] for k in range(len(gts))])
    err_t = np.full((len(gts), n_inst, 3), np.nan)
    err_R = [[None] * n_inst for _ in gts]
    unfollowed = np.zeros((len(gts), n_inst), bool)
    ids = np.full((len(gts), n_inst), -1)
    for k, (ests, gt_list) in enumerate(zip(estimates, gts)):
        for j, gt in enumerate(gt_list):
            mine = [e for e in ests if e[0] == gt.obj_id]
            unfollowed[k, j] = not any(box_iou(e[5], infos[k][j].bbox_visib) > UNFOLLOWED_IOU for e in mine)
            if not mine:
                continue
            errors = [_error(gt.obj_id, e[1], e[2], gt, points, symmetric) for e in mine]
            b = int(np.argmin(errors))
            if errors[b] < 0.1 * diameters[gt.obj_id]:
                correct[k, j] = True
                err_t[k, j] = mine[b][2] - gt.t
                err_R[k][j] = mine[b][1] @ gt.R.T
                ids[k, j] = -1 if mine[b][4] is None else mine[b][4]
    targets = visible >= VISIBLE
    jit_t, jit_R = [], []
    for k in range(1, len(gts)):
        for j in range(n_inst):
            if correct[k, j] and correct[k - 1, j]:
                jit_t.append(float(np.linalg.norm(err_t[k, j] - err_t[k - 1, j])))
                c = (np.trace(err_R[k][j] @ err_R[k - 1][j].T) - 1) / 2
                jit_R.append(float(np.degrees(np.arccos(np.clip(c, -1, 1)))))
    return {"add_s_recall": round(float(correct[targets].mean()), 4), "targets": int(targets.sum()),
            "unfollowed": round(float(unfollowed[targets].mean()), 4),
            "jitter_mm": round(float(np.mean(jit_t)), 3) if jit_t else None,
            "jitter_deg": round(float(np.mean(jit_R)), 3) if jit_R else None,
            "recovery_frames": _recoveries(visible, correct), "id_switches": _switches(ids)}


def _recoveries(visible: np.ndarray, correct: np.ndarray) -> list[int | None]:
    out: list[int | None] = []
    for j in range(visible.shape[1]):
        hidden = visible[:, j] == 0.0
        k = 0
        while k < len(hidden):
            if hidden[k] and k > 0:
                end = k
                while end < len(hidden) and hidden[end]:
                    end += 1
                back = next((m for m in range(end, len(hidden)) if visible[m, j] >= 0.5), None)
                if back is not None:
                    fixed = next((m for m in range(back, len(hidden)) if correct[m, j]), None)
                    out.append(None if fixed is None else fixed - back)
                k = end
            k += 1
    return out


def _switches(ids: np.ndarray) -> int | None:
    if np.all(ids == -1):
        return None
    n = 0
    for j in range(ids.shape[1]):
        seen = [i for i in ids[:, j] if i >= 0]
        n += sum(int(a != b) for a, b in zip(seen, seen[1:]))
    return int(n)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--checkpoints", nargs="+", required=True)
    p.add_argument("--detector", required=True)
    p.add_argument("--runtime", default="onnxruntime", choices=("torch", "onnxruntime"))
    p.add_argument("--scenes", type=int, nargs="+", default=None)
    p.add_argument("--no-vsd", action="store_true")
    p.add_argument("--min-confidence", type=float, default=None,
                   help="the PnP's success floor for both methods (default: the estimator's)")
    p.add_argument("--redetect-every", type=int, default=None, help="TrackSettings.redetect_every (default: its)")
    p.add_argument("--max-instances", type=int, default=None, help="TrackSettings.max_instances (default: its)")
    p.add_argument("--search-frames", type=int, default=None, help="TrackSettings.search_frames (default: its)")
    p.add_argument("--box-margin", type=float, default=None, help="TrackSettings.box_margin (default: its)")
    p.add_argument("--min-score", type=float, default=None, help="TrackSettings.min_score (default: its)")
    args = p.parse_args(argv)
    chosen = {"redetect_every": args.redetect_every, "max_instances": args.max_instances,
              "search_frames": args.search_frames, "box_margin": args.box_margin, "min_score": args.min_score}
    tracker_settings = {k: v for k, v in chosen.items() if v is not None}
    load0 = os.getloadavg()
    ds = BopDataset(args.dataset)
    split = ds.split(args.split)
    meshes, infos = load_models_dir(ds.models_dir)
    points = {o: np.asarray(m.vertices, np.float64)[:: max(1, len(m.vertices) // 2000)] for o, m in meshes.items()}
    symmetric = {o: bool(i.symmetries_discrete or i.symmetries_continuous) for o, i in infos.items()}
    diameters = {o: i.diameter for o, i in infos.items()}
    extra = {} if args.min_confidence is None else {"min_confidence": args.min_confidence}
    estimator = Estimator.from_checkpoints(args.checkpoints, detector=args.detector, runtime=args.runtime, **extra)
    report: dict = {"dataset": args.dataset, "split": args.split, "runtime": args.runtime, "scenes": {},
                    "min_confidence": estimator.settings.pnp.min_confidence,
                    **{k: getattr(TrackSettings(**tracker_settings), k) for k in chosen},
                    "threads": os.cpu_count()}
    rows: dict[str, list[PoseResult]] = {m: [] for m in METHODS}
    for scene_id in args.scenes if args.scenes is not None else split.scene_ids:
        scene = split.scene(scene_id)
        ids = scene.image_ids
        frames = [scene.read_rgb(i) for i in ids]
        K = scene.camera(ids[0]).K
        gts = [scene.gt(i) for i in ids]
        gt_infos = [scene.gt_info(i) for i in ids]
        estimator.estimate(frames[0], K)  # warm: numba kernels and sessions loaded before timing
        block = {"frames": len(frames), "instances": len(gts[0])}
        for m in METHODS:
            ests, ms = run_method(m, estimator, frames, K, tracker_settings)
            block[m] = {**score(ests, gts, gt_infos, points, symmetric, diameters),
                        "fps": round(1e3 * len(ms) / sum(ms), 2), "median_ms": round(float(np.median(ms)), 2)}
            rows[m] += [PoseResult(scene_id, im, o, s, R, t, ms[k] / 1e3) for k, im in enumerate(ids)
                        for (o, R, t, s, _, _) in ests[k]]
        for m in ("tracker", "tracker_smooth"):
            base, mine = block["per_frame"], block[m]
            mine["jitter_ratio_mm"] = None if not (base["jitter_mm"] and mine["jitter_mm"]) else \
                round(mine["jitter_mm"] / base["jitter_mm"], 3)
            mine["jitter_ratio_deg"] = None if not (base["jitter_deg"] and mine["jitter_deg"]) else \
                round(mine["jitter_deg"] / base["jitter_deg"], 3)
            rec = [r for r in mine["recovery_frames"]]
            mine["targets_met"] = {
                "fps_30_one_object" if block["instances"] == 1 else "fps_15_three": mine["fps"] >= (
                    30 if block["instances"] == 1 else 15),
                "add_s_at_least_per_frame": mine["add_s_recall"] >= base["add_s_recall"],
                "jitter_at_most_half": mine["jitter_ratio_mm"] is not None and mine["jitter_ratio_mm"] <= 0.5,
                "recovery_within_3": None if not rec else all(r is not None and r <= 3 for r in rec),
                "no_id_switch": mine["id_switches"] == 0}
        report["scenes"][str(scene_id)] = block
    with tempfile.TemporaryDirectory() as tmp:
        for m in METHODS:
            csv = Path(tmp) / f"{m.replace('_', '-')}_video-{args.split}.csv"
            save_results_csv(csv, rows[m])
            scores = evaluate_results(args.dataset, args.split, csv, with_vsd=not args.no_vsd, progress=False)
            report[f"ar_{m}"] = round(float(scores["bop19"]["AR"]), 4)
    report["load"] = [round(v, 2) for v in (*load0, *os.getloadavg())]
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
