"""How long ``hccepose eval`` takes for N estimates (the issue's target: 1,000 in under a minute on 2 cores).

Writes a synthetic test split (640x480, the built-in drill and can), a results CSV with every GT pose perturbed
(a few mm, a few degrees) until N estimates exist, and times evaluate_results with and without VSD (the
baseline: VSD is the part that renders depth). Prints one JSON object.
Usage: python benchmarks/eval_speed.py [--estimates 1000] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from hccepose.bop import BopDataset, PoseResult, save_results_csv
from hccepose.core.geometry import rotation_about_axis
from hccepose.evaluate.api import evaluate_results
from hccepose.synth import SynthConfig, generate_split


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--estimates", type=int, default=1000)
    parser.add_argument("--out", help="working folder (default: a temporary one)")
    args = parser.parse_args()
    root = Path(args.out or tempfile.mkdtemp()) / "evalspeed"
    images = max(1, args.estimates // 4)
    synth_s = time.perf_counter()
    if not (root / "test").is_dir():
        generate_split(SynthConfig(out=root, objects=("drill", "can"), split="test", scenes=max(1, images // 25),
                                   images_per_scene=min(images, 25), seed=5, targets_per_scene=(3, 5),
                                   progress=False, workers=2))
    synth_s = time.perf_counter() - synth_s
    rng = np.random.default_rng(0)
    split = BopDataset(root).split("test")
    results = []
    for scene_id in split.scene_ids:
        scene = split.scene(scene_id)
        for im_id in scene.image_ids:
            for gt in scene.gt(im_id):
                R = gt.R @ rotation_about_axis(rng.normal(size=3), np.radians(rng.uniform(0, 10)))
                results.append(PoseResult(scene_id, im_id, gt.obj_id, float(rng.uniform()), R,
                                          gt.t + rng.normal(0, 5, 3), 0.1))
    results = results[: args.estimates]
    csv = root / "bench_evalspeed-test.csv"
    save_results_csv(csv, results)
    timings = {}
    for vsd in (False, True):
        start = time.perf_counter()
        scores = evaluate_results(root, "test", csv, with_vsd=vsd, progress=False)
        timings["with_vsd" if vsd else "without_vsd_baseline"] = {
            "seconds": round(time.perf_counter() - start, 2), "AR": scores["bop19"]["AR"],
            "targets": scores["targets"]}
    print(json.dumps({"estimates": len(results), "synth_seconds": round(synth_s, 1), **timings}, indent=2))


if __name__ == "__main__":
    main()
