"""End-to-end pose throughput as a user runs it (image file -> boxes -> crops -> network -> decode -> PnP), torch
against onnxruntime in the same run: one JSON object on stdout.

- Data: a BOP split of 640x480 images (``--dataset``, ``--split``; the demo's kind: ``benchmarks/detector.py``
  makes one in /tmp/hccepose-det-bench/ds) and a trained pose run of its object (``--checkpoint``).
- ``gt_boxes``: per image N objects (``--objects``, default 1 5 10): the image's GT boxes (bbox_visib), repeated
  when the image has fewer than N, box k given to object k; the N objects are N copies of the checkpoint's
  network under ids 1..N, so each has its own network call as distinct objects would. Configurations:
  ``baseline`` (torch, one image per call, PnP one at a time: the path before batching), ``torch``,
  ``onnxruntime`` and ``onnxruntime_int8_static`` (``--batch-images`` images per ``estimate_batch`` call,
  ``--pnp-threads`` PnP threads); ``--configs`` picks some of them.
  Per configuration: ms per pose of each stage (``read``: the image file; ``crop``, ``network``, ``decode``,
  ``pnp`` from the estimates' timings, so with PnP threads ``pnp`` is summed thread time), wall ms per image and
  poses/s (wall clock, reading included).
- ``detector``: the same with the detector in the loop (``--detector``; the onnxruntime configuration runs its
  ONNX export), its boxes of score >= ``--min-score``, the real network only.
- ``network``: ms per crop of the network stage alone (batch ``--crop-batch``) for torch, onnxruntime and
  onnxruntime int8 (dynamic quantisation, and static: calibrated on ``--calibration-split``'s GT crops, never the
  timed split's), for the checkpoint and for the ``resnet34`` preset (random weights: the network's cost does not
  depend on them); ``ratio`` = torch / onnxruntime.
- ``accuracy`` (``--accuracy``): ADD(-S) on the split with GT boxes (``hccepose.evaluate``) for torch,
  onnxruntime and both int8s; ``delta`` to torch.
- ``load``: os.getloadavg() at the start and the end (the machine may be shared: compare ratios in one run).

``--threads N`` sets torch's and onnxruntime's threads and (unless ``--pnp-threads`` is given) the PnP threads.
``--device cuda``: torch and onnxruntime (onnxruntime-gpu) on the GPU. The cold start (fresh processes) is
``benchmarks/cold_start.py``'s.

Usage: ``python benchmarks/throughput.py --checkpoint RUN --dataset DS [--detector DRUN] [--threads 2]
[--pnp-threads 2] [--accuracy]``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from hccepose.bop import BopDataset
from hccepose.detect.boxes import BoxDetection, GTBoxes
from hccepose.detect.predictor import Detector
from hccepose.inference.estimator import STAGES, Estimator, ObjectNetwork, resolve_checkpoint
from hccepose.inference.runtime import OnnxPoseNetwork
from hccepose.model.checkpoint import Checkpoint, build_model, load_checkpoint
from hccepose.model.export import export_pose_network, quantize_int8, quantize_int8_static
from hccepose.model.network import PRESETS, build_network


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def _images(dataset: Path, split: str, count: int) -> list[tuple[object, int, int]]:
    """(scene, scene_id, im_id) of the split's first ``count`` images."""
    bop_split = BopDataset(dataset).split(split)
    out = []
    for sid in bop_split.scene_ids:
        scene = bop_split.scene(sid)
        out.extend((scene, sid, i) for i in scene.image_ids)
    return out[:count]


def _boxes(gt: GTBoxes, sid: int, im_id: int, n: int) -> list[BoxDetection]:
    """n boxes of the image's GT boxes (repeated), box k for object k + 1."""
    base = gt.detections(sid, im_id)
    return [dataclasses.replace(base[k % len(base)], obj_id=k + 1) for k in range(n)] if base else []


def _networks(template: ObjectNetwork, n: int) -> list[ObjectNetwork]:
    return [dataclasses.replace(template, obj_id=k + 1) for k in range(n)]


def _run(est: Estimator, items: list, boxes_of, batch_images: int, detector: Detector | None = None) -> dict:
    """Time the loop over ``items`` in chunks of ``batch_images`` images (reading and detection included)."""
    stage_ms = {s: 0.0 for s in ("read", "detect", *STAGES)}
    poses = 0
    start = time.perf_counter()
    for c in range(0, len(items), batch_images):
        chunk = items[c:c + batch_images]
        t0 = time.perf_counter()
        images = [scene.read_rgb(im_id) for scene, _, im_id in chunk]
        Ks = [scene.camera(im_id).K for scene, _, im_id in chunk]
        t1 = time.perf_counter()
        if detector is not None:
            dets = [detector.detect(im) for im in images]
        else:
            dets = [boxes_of(sid, im_id) for _, sid, im_id in chunk]
        t2 = time.perf_counter()
        stage_ms["read"] += (t1 - t0) * 1e3
        stage_ms["detect"] += (t2 - t1) * 1e3 if detector is not None else 0.0
        for estimates in est.estimate_batch(images, Ks, dets, image_mask=False):
            for e in estimates:
                poses += 1
                for s in STAGES:
                    stage_ms[s] += e.timings_ms.get(s, 0.0)
    wall = time.perf_counter() - start
    per_pose = {s: round(v / max(poses, 1), 3) for s, v in stage_ms.items()}
    return {"poses": poses, "images": len(items), "ms_per_pose": per_pose,
            "wall_ms_per_image": round(wall * 1e3 / len(items), 2),
            "poses_per_s": round(poses / wall, 1) if wall > 0 else None}


CONFIGS = ("baseline", "torch", "onnxruntime", "onnxruntime_int8_static")


def _estimators(template: ObjectNetwork, onnx_models: dict[str, OnnxPoseNetwork], n: int, args: argparse.Namespace
                ) -> dict[str, tuple[Estimator, int]]:
    """name -> (estimator, images per call) of the configurations in ``args.configs``."""
    out = {}
    for name in args.configs:
        if name == "baseline":
            out[name] = (Estimator(_networks(template, n), device=args.device, seed=args.seed), 1)
        elif name == "torch":
            out[name] = (Estimator(_networks(template, n), device=args.device, pnp_threads=args.pnp_threads,
                                   seed=args.seed), 0)
        else:
            nets = _networks(dataclasses.replace(template, model=onnx_models[name]), n)
            out[name] = (Estimator(nets, device=args.device, runtime="onnxruntime", pnp_threads=args.pnp_threads,
                                   seed=args.seed), 0)
    return out


def gt_box_throughput(args: argparse.Namespace, template: ObjectNetwork, onnx_models: dict) -> dict:
    items = _images(args.dataset, args.split, args.images)
    gt = GTBoxes(BopDataset(args.dataset).split(args.split), [template.obj_id])
    out: dict = {}
    for n in args.objects:
        out[str(n)] = {}
        for name, (est, per_call) in _estimators(template, onnx_models, n, args).items():
            batch = per_call or args.batch_images
            _run(est, items[:batch], lambda s, i, n=n: _boxes(gt, s, i, n), batch)  # warm-up (compile, init)
            out[str(n)][name] = _run(est, items, lambda s, i, n=n: _boxes(gt, s, i, n), batch)
        base = out[str(n)].get("baseline", {}).get("poses_per_s")
        for name in args.configs:
            if name != "baseline" and base:
                out[str(n)][f"speedup_{name}_vs_baseline"] = round(out[str(n)][name]["poses_per_s"] / base, 2)
    return out


def detector_throughput(args: argparse.Namespace, template: ObjectNetwork, onnx_models: dict) -> dict:
    """The loop with the detector: torch's for baseline and torch, its onnxruntime export for onnxruntime, its
    static int8 export (calibrated on ``--calibration-split``'s images) for onnxruntime_int8_static; and the COCO
    box AP of the two exports on the whole split."""
    from hccepose.detect.export import export_detector, load_onnx_detector, quantize_detector_static
    from hccepose.detect.predictor import detect_split
    from hccepose.evaluate.detections import coco_box_ap, split_gt_boxes
    from hccepose.inference.calibrate import calibration_images

    data = export_detector(args.detector)
    int8 = quantize_detector_static(data, calibration_images(args.dataset, args.calibration_split,
                                                             args.calibration_crops, seed=args.seed))
    detectors = {"torch": Detector.from_checkpoint(args.detector, device=args.device, min_score=args.min_score)}
    for name, model in (("onnxruntime", data), ("onnxruntime_int8_static", int8)):
        detectors[name] = load_onnx_detector(model, threads=args.threads, device=args.ort_device,
                                             min_score=args.min_score)
    items = _images(args.dataset, args.split, args.images)
    out: dict = {}
    for name, (est, per_call) in _estimators(template, onnx_models, 1, args).items():
        batch = per_call or args.batch_images
        detector = detectors[name if name.startswith("onnxruntime") else "torch"]
        _run(est, items[:batch], None, batch, detector)
        out[name] = _run(est, items, None, batch, detector)
    split = BopDataset(args.dataset).split(args.split)
    keys = [(sid, im) for sid in split.scene_ids for im in split.scene(sid).image_ids]
    gt = split_gt_boxes(split, detectors["torch"].obj_ids, images=keys)
    for name in ("onnxruntime", "onnxruntime_int8_static"):
        detector = load_onnx_detector(data if name == "onnxruntime" else int8, threads=args.threads,
                                      device=args.ort_device)  # the default floor (0.05), as predict --detector
        scores = coco_box_ap(gt, detect_split(detector, split, keys)[0])
        out[f"box_ap_{name}"] = {k: round(float(v), 4) for k, v in dataclasses.asdict(scores).items()
                                 if isinstance(v, (int, float))}
    return out


def _time_network(fn, crops: np.ndarray, repeats: int) -> float:
    fn(crops)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn(crops)
        best = min(best, time.perf_counter() - t)
    return round(best * 1e3 / len(crops), 3)


def network_stage(ckpt: Checkpoint, args: argparse.Namespace) -> dict:
    """ms per crop (best of ``--repeats``) of the network stage, torch / onnxruntime / both int8s."""
    out = {}
    nets = {"checkpoint": ckpt, "resnet34": dataclasses.replace(
        ckpt, network=PRESETS["resnet34"], weights=build_network(PRESETS["resnet34"]).state_dict(), decode_levels=None)}
    for name, c in nets.items():
        template = ObjectNetwork(c.obj_id, build_model(c), c.info, c.scheme, c.levels, c.input_size, c.output_size)
        est_t = Estimator([template], device=args.device)
        data = export_pose_network(c)
        runs = {"torch": lambda x, e=est_t, o=c.obj_id: e.probabilities(e.networks[o], x)}
        calibration = _calibration(args, c, 4 if name == "resnet34" else None)  # resnet34: seconds per crop
        for kind, model in (("onnxruntime", data), ("onnxruntime_int8", quantize_int8(data)),
                            ("onnxruntime_int8_static", quantize_int8_static(data, calibration))):
            net = OnnxPoseNetwork(model, threads=args.threads, device=args.ort_device)
            runs[kind] = net
        s, big = c.input_size, name == "resnet34"  # resnet34 on a CPU: about a second per crop, so fewer
        batch, repeats = (min(2, args.crop_batch), 1) if big and args.device == "cpu" else (args.crop_batch,
                                                                                           args.repeats)
        crops = np.random.default_rng(0).integers(0, 256, (batch, s, s, 3), dtype=np.uint8)
        res = {kind: _time_network(fn, crops, repeats) for kind, fn in runs.items()}
        res["crops"] = batch
        res["ratio_torch_over_onnxruntime"] = round(res["torch"] / res["onnxruntime"], 2)
        res["ratio_torch_over_int8"] = round(res["torch"] / res["onnxruntime_int8"], 2)
        res["ratio_torch_over_int8_static"] = round(res["torch"] / res["onnxruntime_int8_static"], 2)
        res["backbone"] = c.network.backbone
        res["input_size"] = s
        out[name] = res
    return out


def _calibration(args: argparse.Namespace, ckpt: Checkpoint, count: int | None = None) -> np.ndarray:
    """Static int8's calibration crops: ``--calibration-split``'s GT crops (never the timed / scored split)."""
    from hccepose.inference.calibrate import calibration_crops

    if args.calibration_split == args.split:
        raise SystemExit("--calibration-split must differ from --split (no calibration on the scored split)")
    return calibration_crops(args.dataset, args.calibration_split, ckpt.obj_id, ckpt.input_size, ckpt.crop_scale,
                             count or args.calibration_crops, seed=args.seed)


def accuracy(args: argparse.Namespace, onnx_bytes: bytes, int8_static: bytes) -> dict:
    """ADD(-S) on the split with GT boxes: torch, onnxruntime, onnxruntime int8 (dynamic and static)."""
    from hccepose.evaluate.api import evaluate_results
    from hccepose.inference.config import PredictConfig
    from hccepose.inference.predict import predict_split

    out: dict = {}
    with tempfile.TemporaryDirectory(prefix="hccepose-throughput-") as tmp:
        models = {"onnxruntime": onnx_bytes, "onnxruntime_int8": quantize_int8(onnx_bytes),
                  "onnxruntime_int8_static": int8_static}
        for name in ("torch", *models):
            if name == "torch":
                est = Estimator.from_checkpoints([args.checkpoint], device=args.device, seed=args.seed)
            else:
                model = models[name]
                est = Estimator([ObjectNetwork.from_onnx(OnnxPoseNetwork(model, threads=args.threads,
                                                                         device=args.ort_device))],
                                runtime="onnxruntime", seed=args.seed)
            summary = predict_split(PredictConfig(dataset=args.dataset, split=args.split, checkpoints=[args.checkpoint],
                                                  out=Path(tmp) / name, gt_boxes=True, progress=False,
                                                  coords=False, threads=str(args.threads)), est)
            scores = evaluate_results(args.dataset, args.split, summary.results_csv, with_vsd=False, progress=False)
            out[name] = {k: round(v, 4) for k, v in scores["add_s"].items()}
    for name in models:
        out[f"delta_{name}"] = {k: round(out[name][k] - out["torch"][k], 4) for k in out["torch"]}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="trained pose run (or its best.pt / last.pt)")
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--detector", type=Path, help="detector run: also time the loop with it")
    p.add_argument("--min-score", type=float, default=0.3, help="detector boxes kept from this score")
    p.add_argument("--objects", type=int, nargs="+", default=[1, 5, 10])
    p.add_argument("--images", type=int, default=20, help="images timed per configuration")
    p.add_argument("--batch-images", type=int, default=4, help="images per estimate_batch call")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--pnp-threads", type=int, help="PnP threads of torch and onnxruntime [--threads]")
    p.add_argument("--device", default="cpu")
    p.add_argument("--crop-batch", type=int, default=5)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=CONFIGS, help="configurations timed")
    p.add_argument("--calibration-split", default="val", help="static int8's calibration split [val]")
    p.add_argument("--calibration-crops", type=int, default=64)
    p.add_argument("--accuracy", action="store_true")
    p.add_argument("--skip-throughput", action="store_true", help="leave out gt_boxes and detector")
    p.add_argument("--skip-network", action="store_true", help="leave out the network stage part")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    args.pnp_threads = args.pnp_threads or args.threads
    args.checkpoint = resolve_checkpoint(args.checkpoint)
    ckpt = load_checkpoint(args.checkpoint)
    result: dict = {"load_start": _load(), "threads": args.threads, "device": args.device,
                    "checkpoint": str(args.checkpoint), "backbone": ckpt.network.backbone,
                    "input_size": ckpt.input_size, "dataset": str(args.dataset), "split": args.split,
                    "images": args.images, "batch_images": args.batch_images, "pnp_threads": args.pnp_threads,
                    "torch": torch.__version__}
    import onnxruntime

    result["onnxruntime"] = onnxruntime.__version__
    args.ort_device = args.device
    if args.device.startswith("cuda") and "CUDAExecutionProvider" not in onnxruntime.get_available_providers():
        args.ort_device = "cpu"  # onnxruntime without CUDA (onnxruntime-gpu not installed): its figures on the CPU
    result["onnxruntime_device"] = args.ort_device
    data = export_pose_network(ckpt)
    template = ObjectNetwork(ckpt.obj_id, build_model(ckpt), ckpt.info, ckpt.scheme, ckpt.levels, ckpt.input_size,
                             ckpt.output_size, ckpt.crop_scale, ckpt.decode_levels)
    int8_static = quantize_int8_static(data, _calibration(args, ckpt))
    onnx_models = {name: OnnxPoseNetwork(model, threads=args.threads, device=args.ort_device)
                   for name, model in (("onnxruntime", data), ("onnxruntime_int8_static", int8_static))}
    parts = {"network": None if args.skip_network else lambda: network_stage(ckpt, args),
             "gt_boxes": None if args.skip_throughput else lambda: gt_box_throughput(args, template, onnx_models),
             "detector": None if args.skip_throughput or args.detector is None else
             lambda: detector_throughput(args, template, onnx_models),
             "accuracy": (lambda: accuracy(args, data, int8_static)) if args.accuracy else None}
    for name, part in parts.items():
        if part is None:
            continue
        try:
            result[name] = part()
        except Exception as exc:  # a part that fails is reported in the JSON object, the others still run
            result[name] = {"error": f"{type(exc).__name__}: {exc}"}
        print(f"{name} done", file=sys.stderr, flush=True)
    result["load_end"] = _load()
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
