"""The 2D detector on the demo's kind of dataset: one JSON object on stdout.

- Data (made once, kept in ``--data``): ``hccepose synth --objects drill --placement resting``, ``train_pbr``
  ``--scenes`` x ``--images-per-scene`` with seed 0, and a ``test`` split (``--test-scenes`` x 5, seed 1, scene
  ids from 100).
- Training: ``hccepose detector train`` with the ``cpu`` preset for ``--iterations`` steps (fixed, so the
  scores do not depend on the machine's load), ``--minutes`` optionally capping it; the wall time is reported.
- Scores: COCO AP / AP50 / AP75 on the test split (``hccepose.evaluate.detections``).
- Speed: median / mean ms of ``Detector.detect`` per 640x480 test image (``--threads`` torch threads); the
  baseline in the same run is the same network at full resolution (input_scale 1.0, ``baseline_full_resolution``),
  what the cpu preset's half resolution saves.
- ``load``: os.getloadavg() before training, after training and after timing (the machine may be shared).

Usage: ``python benchmarks/detector.py [--data /tmp/hccepose-det-bench] [--iterations 1000] [--minutes 6]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def _hccepose(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "hccepose.cli", *args], check=True, stdout=subprocess.DEVNULL)


def make_data(root: Path, scenes: int, images_per_scene: int, test_scenes: int) -> None:
    """The train_pbr and test splits (skipped when present)."""
    common = ["--objects", "drill", "--out", str(root), "--placement", "resting", "--no-progress"]
    if not (root / "train_pbr").is_dir():
        _hccepose("synth", *common, "--split", "train_pbr", "--scenes", str(scenes), "--images-per-scene",
                  str(images_per_scene), "--seed", "0")
    if not (root / "test").is_dir():
        _hccepose("synth", *common, "--split", "test", "--scenes", str(test_scenes), "--images-per-scene", "5",
                  "--seed", "1", "--first-scene-id", "100")


def time_detector(detector, images: list) -> dict:  # noqa: ANN001
    """Median / mean ms per image of ``detector.detect`` (after two warm-up images)."""
    import numpy as np

    for img in images[:2]:
        detector.detect(img)
    times = []
    for img in images:
        detector.detect(img)
        times.append(detector.last_time_s * 1000)
    return {"median_ms": round(float(np.median(times)), 1), "mean_ms": round(float(np.mean(times)), 1),
            "n_images": len(images)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="/tmp/hccepose-det-bench/ds")
    ap.add_argument("--run", default=None, help="run folder [DATA/../run-ITERATIONS]")
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--images-per-scene", type=int, default=15)
    ap.add_argument("--test-scenes", type=int, default=10)
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--minutes", type=float, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--fresh", action="store_true", help="retrain even when the run folder holds a checkpoint")
    args = ap.parse_args()

    import torch

    from hccepose.bop import BopDataset, Detection
    from hccepose.core.threads import set_threads
    from hccepose.detect.predictor import Detector
    from hccepose.evaluate.detections import coco_box_ap, split_gt_boxes

    root = Path(args.data)
    make_data(root, args.scenes, args.images_per_scene, args.test_scenes)
    run = Path(args.run or root.parent / f"run-{args.iterations}")
    out: dict = {"data": str(root), "run": str(run), "iterations": args.iterations, "minutes": args.minutes,
                 "load_before": _load(), "cpu_count": os.cpu_count()}
    if args.fresh or not (run / "detector.pt").is_file():
        if (run / "detector.pt").is_file():
            (run / "detector.pt").unlink()
        t0 = time.monotonic()
        extra = ["--minutes", str(args.minutes)] if args.minutes else []
        _hccepose("detector", "train", "--dataset", str(root), "--out", str(run), "--iterations",
                  str(args.iterations), "--no-progress", "--no-tensorboard", "--device", "cpu", *extra)
        out["train_seconds"] = round(time.monotonic() - t0, 1)
    out["load_after_train"] = _load()
    rec = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    out["steps"], out["final_loss"] = rec[-1]["step"], round(rec[-1]["loss"], 4)

    set_threads(args.threads)
    split = BopDataset(root).split("test")
    keys = [(s.scene_id, i) for s in split.scenes() for i in s.image_ids]
    images = [split.scene(s).read_rgb(i) for s, i in keys]
    detector = Detector.from_checkpoint(run, min_score=0.01)
    dets = [Detection(s, i, d.obj_id, d.score, d.bbox) for (s, i), img in zip(keys, images)
            for d in detector.detect(img)]
    scores = coco_box_ap(split_gt_boxes(split), dets)
    out.update({"AP": round(scores.AP, 4), "AP50": round(scores.AP50, 4), "AP75": round(scores.AP75, 4),
                "n_gt": scores.n_gt, "n_images": scores.n_images})
    out["inference"] = {"threads": args.threads, "image": list(images[0].shape), **time_detector(detector, images)}
    full = Detector(detector.net, type(detector.cfg)(**{**detector.cfg.to_dict(), "obj_ids": detector.cfg.obj_ids,
                                                       "input_scale": 1.0}), min_score=0.01)
    out["baseline_full_resolution"] = time_detector(full, images[:10])
    out["load_after_timing"] = _load()
    out["torch_threads"] = torch.get_num_threads()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
