"""One shared network for the four built-in objects against one network per object: one JSON object on stdout.

Dataset (made once into ``--data`` and reused while its settings match): the four built-in objects (drill,
block, cup, can: ids 1-4) in one synthetic BOP dataset: ``train_pbr``, ``val`` (held-out scenes) and ``test``
(other scenes and seeds), several targets per image so that most images hold every object.

Per seed (``--seeds``), the cpu recipe's network and settings (the demo's: lite at 64 px, 4 levels, batch 32, a
warmed-up cosine from lr 6e-3) with ``--threads`` fixed, ``S = --steps``:

- ``per_object``: ``train --obj-ids all``: one network per object, S steps each (4 S steps in all);
- ``shared_same_total``: ``train --obj-ids all --shared``: one network, 4 S steps (the per-object networks' total);
- ``shared_one_network``: one network, S steps: 1/4 of the steps, the compute of ONE per-object network (the
  issue's accuracy target compares this one).

Each run's decode levels are chosen on ``val`` (as training does); each is scored on ``--score-split`` with GT
boxes (the oracle: the pose networks are compared, not a detector): BOP19 AR and ADD(-S) 0.1 d recall per object
and their mean over the objects, and its training wall seconds. ``--conditionings heads film`` trains the shared
runs once per conditioning (the choice between them: ``--score-split val``).

Inference (``timing``): the ``--score-split`` images in which all four objects are visible, GT boxes, each image
estimated by the four per-object networks (four forward passes) and by the shared network (one), alternating, on
the same images in the same process; the median per image of the network stage (summed over the image's crops)
and of the whole estimate (crop, network, decode, PnP), in ms.

Usage (what the README reports)::

    python benchmarks/shared_network.py --data /tmp/shared_data --out /tmp/shared_bench --steps 300 --seeds 0 \\
        --threads 1 --pretrained /tmp/shared_data/trunk_demo_s0.pt --conditionings film

(``--pretrained``: the trunk weights of the demo's drill network, README; from random weights a few hundred steps
learn almost nothing.) ``--same-total-seeds``: the seeds that also train shared_same_total. The README's longer
runs: ``--steps 1200 --seeds 0`` (and ``--seeds 1``) and ``--steps 4800 --seeds 0``, each with ``--runs per_object
shared_one_network``; a run folder that exists is resumed (a finished one is only scored).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

OBJECTS = ("drill", "block", "cup", "can")
RUNS = ("per_object", "shared_same_total", "shared_one_network")


def build_dataset(args: argparse.Namespace) -> dict:
    """The four-object dataset in ``args.data`` (reused when ``bench_dataset.json`` there has these settings)."""
    from hccepose.synth import SynthConfig, generate_split

    data = Path(args.data)
    key = {"objects": OBJECTS, "train_scenes": args.train_scenes, "images_per_scene": args.images_per_scene,
           "val_scenes": args.val_scenes, "test_scenes": args.test_scenes, "test_images": args.test_images_per_scene,
           "width": args.width, "height": args.height, "targets": args.targets, "seed": 0}
    marker = data / "bench_dataset.json"
    if marker.is_file() and json.loads(marker.read_text()) == json.loads(json.dumps(key)):
        return {"cached": True, **key}
    t0 = time.perf_counter()
    common = {"out": data, "objects": OBJECTS, "width": args.width, "height": args.height, "workers": 1,
              "progress": False, "placement": "resting", "targets_per_scene": tuple(args.targets), "overwrite": True}
    generate_split(SynthConfig(split="train_pbr", scenes=args.train_scenes, images_per_scene=args.images_per_scene,
                               seed=0, distractors=2, **common))
    held_out = {"images_per_scene": args.test_images_per_scene, "distractors": 3, **common}
    generate_split(SynthConfig(split="val", scenes=args.val_scenes, seed=20_000, first_scene_id=2000, **held_out))
    generate_split(SynthConfig(split="test", scenes=args.test_scenes, seed=10_000, first_scene_id=1000, **held_out))
    marker.write_text(json.dumps(key))
    return {"cached": False, "seconds": round(time.perf_counter() - t0, 1), **key}


def train_config(args: argparse.Namespace, seed: int, steps: int, out: Path):
    from hccepose.train.config import TrainConfig, recipe

    return TrainConfig.from_dict({
        **recipe("cpu"), "dataset": str(args.data), "split": "train_pbr", "iterations": steps, "seed": seed,
        "threads": str(args.threads), "device": "cpu", "out": str(out), "progress": False, "tensorboard": False,
        "val_split": "val", "val_interval": steps, "val_max_instances": args.val_instances,
        "checkpoint_interval": max(steps, 1), "pretrained": args.pretrained,
    }, source="benchmark")


def train_run(args: argparse.Namespace, name: str, conditioning: str, seed: int, out: Path) -> tuple[list, float]:
    """Train one of RUNS; returns (checkpoint files, training wall seconds)."""
    from hccepose.model.checkpoint_files import LAST_CHECKPOINT
    from hccepose.train.objects import object_dir, train_objects
    from hccepose.train.shared import train_shared

    ids = list(range(1, len(OBJECTS) + 1))
    t0 = time.perf_counter()
    if name == "per_object":
        summary = train_objects(train_config(args, seed, args.steps, out), ids, out, resume=out.is_dir())
        bad = [o for o in summary["objects"] if o["status"] != "completed"]
        if bad:
            raise RuntimeError(f"per-object training failed: {bad}")
        return [object_dir(out, i) / LAST_CHECKPOINT for i in ids], time.perf_counter() - t0
    steps = args.steps * len(ids) if name == "shared_same_total" else args.steps
    result = train_shared(train_config(args, seed, steps, out), ids, conditioning, resume=out.is_dir())
    if result.status != "completed":
        raise RuntimeError(f"{name}: training {result.status}")
    return [result.last_checkpoint], time.perf_counter() - t0


def score(args: argparse.Namespace, checkpoints: list, out: Path) -> dict:
    """Predict ``--score-split`` with GT boxes and evaluate: AR / ADD(-S) per object and their means."""
    from hccepose.evaluate.api import evaluate_results
    from hccepose.inference.config import PredictConfig
    from hccepose.inference.predict import predict_split

    summary = predict_split(PredictConfig(dataset=args.data, split=args.score_split, checkpoints=checkpoints, out=out,
                                          gt_boxes=True, threads=str(args.threads), progress=False, coords=False))
    scores = evaluate_results(args.data, args.score_split, summary.results_csv, progress=False)
    per = {obj: {"AR": round(b["bop19"]["AR"], 4), "ADD_S": round(b["add_s"]["recall_0.1d"], 4)}
           for obj, b in sorted(scores["per_object"].items(), key=lambda kv: int(kv[0]))}
    return {"per_object": per, "mean_AR": round(statistics.mean(p["AR"] for p in per.values()), 4),
            "mean_ADD_S": round(statistics.mean(p["ADD_S"] for p in per.values()), 4)}


def all_object_images(args: argparse.Namespace) -> list[tuple]:
    """(image, K, GT boxes) of the score split's images in which every object is visible."""
    from hccepose.bop import BopDataset
    from hccepose.detect.boxes import GTBoxes

    split = BopDataset(args.data).split(args.score_split)
    boxes = GTBoxes(split)
    out = []
    for scene_id in split.scene_ids:
        scene = split.scene(scene_id)
        for im_id in scene.image_ids:
            dets = boxes.detections(scene_id, im_id)
            if {d.obj_id for d in dets} == set(range(1, len(OBJECTS) + 1)):
                out.append((scene.read_rgb(im_id), scene.camera(im_id).K, dets))
    return out[:args.timing_images]


def timing(args: argparse.Namespace, per_object: list, shared: list) -> dict:
    """Median ms per image (network stage, whole estimate) of the per-object networks and the shared one."""
    from hccepose.inference.estimator import Estimator

    images = all_object_images(args)
    if not images:
        return {"error": f"no {args.score_split} image holds all {len(OBJECTS)} objects"}
    estimators = {"per_object": Estimator.from_checkpoints(per_object), "shared": Estimator.from_checkpoints(shared)}
    ms: dict[str, dict[str, list]] = {k: {"network": [], "total": [], "forward_passes": []} for k in estimators}
    for est in estimators.values():  # warm-up
        est.estimate(*images[0])
    for r in range(args.timing_repeats):
        order = list(estimators) if r % 2 == 0 else list(reversed(estimators))
        for image, K, dets in images:
            for name in order:
                t0 = time.perf_counter()
                found = estimators[name].estimate(image, K, dets)
                ms[name]["total"].append((time.perf_counter() - t0) * 1e3)
                ms[name]["network"].append(sum(e.timings_ms["network"] for e in found))
                ms[name]["forward_passes"].append(len({id(estimators[name].networks[e.obj_id].model) for e in found}))
    out = {name: {"network_ms": round(statistics.median(v["network"]), 2),
                  "total_ms": round(statistics.median(v["total"]), 2),
                  "forward_passes_per_image": statistics.median(v["forward_passes"])} for name, v in ms.items()}
    out["images"] = len(images)
    out["crops_per_image"] = round(statistics.mean(len(d) for _, _, d in images), 2)
    out["network_speedup"] = round(out["per_object"]["network_ms"] / out["shared"]["network_ms"], 2)
    out["total_speedup"] = round(out["per_object"]["total_ms"] / out["shared"]["total_ms"], 2)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="/tmp/shared_data")
    parser.add_argument("--out", default="/tmp/shared_bench")
    parser.add_argument("--steps", type=int, default=500, help="S: steps of one per-object network")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--runs", nargs="+", choices=RUNS, default=list(RUNS))
    parser.add_argument("--same-total-seeds", type=int, nargs="*",
                        help="the seeds that also train shared_same_total (its 4 S steps cost the most) [all]")
    parser.add_argument("--conditionings", nargs="+", choices=("heads", "film"), default=["heads"])
    parser.add_argument("--score-split", default="test", choices=("test", "val"))
    parser.add_argument("--train-scenes", type=int, default=30)
    parser.add_argument("--images-per-scene", type=int, default=10)
    parser.add_argument("--val-scenes", type=int, default=4)
    parser.add_argument("--test-scenes", type=int, default=8)
    parser.add_argument("--test-images-per-scene", type=int, default=6)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--targets", type=int, nargs=2, default=(5, 7))
    parser.add_argument("--val-instances", type=int, default=32, help="validation crops per object")
    parser.add_argument("--timing-images", type=int, default=12)
    parser.add_argument("--timing-repeats", type=int, default=3)
    parser.add_argument("--synth-only", action="store_true", help="make (or check) the dataset, then stop")
    parser.add_argument("--pretrained", help="trunk weights every run starts from (a local state_dict file)")
    args = parser.parse_args()
    if args.synth_only:
        print(json.dumps(build_dataset(args)))
        return

    import torch

    torch.set_num_threads(args.threads)
    t_start = time.perf_counter()
    report: dict = {"dataset": build_dataset(args), "steps": args.steps, "seeds": args.seeds,
                    "same_total_seeds": args.same_total_seeds if args.same_total_seeds is not None else args.seeds,
                    "threads": args.threads, "score_split": args.score_split, "conditionings": args.conditionings,
                    "pretrained": args.pretrained,
                    "runs": {}}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    last: dict[str, list] = {}
    # the target's pair (per_object, shared_one_network) of every seed first, the timing after the first pair,
    # shared_same_total (4 S steps) last: a run cut short still holds the comparisons that matter most
    order = [(seed, name) for seed in args.seeds for name in args.runs if name != "shared_same_total"]
    order += [(seed, "shared_same_total") for seed in args.seeds if "shared_same_total" in args.runs
              and (args.same_total_seeds is None or seed in args.same_total_seeds)]
    for seed, name in order:
        for conditioning in (["-"] if name == "per_object" else args.conditionings):
            label = name if name == "per_object" or len(args.conditionings) == 1 else f"{name}/{conditioning}"
            folder = out / f"seed{seed}" / label.replace("/", "_")
            checkpoints, seconds = train_run(args, name, conditioning, seed, folder)
            entry = {"train_s": round(seconds, 1), **score(args, checkpoints, folder / f"pred_{args.score_split}")}
            report["runs"].setdefault(label, {})[str(seed)] = entry
            last[label] = checkpoints
            print(json.dumps({"progress": label, "seed": seed, **entry}), file=sys.stderr, flush=True)
            shared = last.get("shared_one_network") or last.get("shared_same_total")
            if "timing" not in report and "per_object" in last and shared:
                report["timing"] = timing(args, last["per_object"], shared)
                print(json.dumps({"timing": report["timing"]}), file=sys.stderr, flush=True)
            (out / "report_partial.json").write_text(json.dumps(report))
    for by_seed in report["runs"].values():
        seeds = list(by_seed.values())
        by_seed["mean_AR"] = round(statistics.mean(s["mean_AR"] for s in seeds), 4)
        by_seed["mean_ADD_S"] = round(statistics.mean(s["mean_ADD_S"] for s in seeds), 4)
        by_seed["train_s"] = round(statistics.mean(s["train_s"] for s in seeds), 1)
    runs = report["runs"]
    if "per_object" in runs and "shared_one_network" in runs:  # both trained for every seed
        gap = round(runs["shared_one_network"]["mean_AR"] - runs["per_object"]["mean_AR"], 4)
        report["target_ar_gap"] = {"shared_one_network_minus_per_object": gap, "target": -0.03, "met": gap >= -0.03}
    report["seconds"] = round(time.perf_counter() - t_start, 1)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
