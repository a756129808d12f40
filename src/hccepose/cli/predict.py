"""``hccepose predict``: poses for a BOP split (or one image) -> BOP results CSV, segmentation JSON, timings.

Boxes: ``--gt-boxes`` (the oracle), ``--detections FILE``, or ``--detector RUN`` (the detector runs here, image by
image, before the pose networks). The inference settings' flags (``--strategy``, ``--iterations``,
``--threshold-px``, ...) are generated from :class:`hccepose.config.InferenceSettings`."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hccepose.bop.results import results_filename
from hccepose.cli import flags
from hccepose.cli._args import check_device, fraction, positive_int
from hccepose.config import InferenceSettings
from hccepose.core.io import check_plain_name
from hccepose.core.threads import parse_threads
from hccepose.inference.predict import load_boxes_file, predict_image, predict_split
from hccepose.inference.runtime import RUNTIMES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoints", nargs="+", required=True,
                        help="checkpoint files, run directories, or the --out folder of train --obj-ids (every "
                             "object run in it)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--dataset", help="BOP dataset folder (split mode)")
    parser.add_argument("--split", default="test", help="split folder (default: test)")
    boxes = parser.add_mutually_exclusive_group()
    boxes.add_argument("--detections", help="BOP/COCO detection JSON with the 2D boxes")
    boxes.add_argument("--gt-boxes", action="store_true", help="use GT boxes (bbox_visib): the oracle")
    boxes.add_argument("--detector", metavar="RUN", help="run this detector (run folder, detector.pt, or its "
                                                         "'hccepose export' .onnx) on each image, then the pose "
                                                         "networks")
    parser.add_argument("--min-score", dest="min_score", type=fraction,
                        help="drop detector / detection-file boxes scored below this [--detector 0.05, file 0]")
    parser.add_argument("--top-k", dest="top_k", type=positive_int,
                        help="at most K boxes per object and image, best first (then the BOP19 inst_count "
                             "selection of the targets file)")
    parser.add_argument("--targets", help="test_targets_bop19.json: the images, and per image and object the "
                                          "inst_count best-scored boxes (BOP19) [the dataset's]")
    parser.add_argument("--image", help="single-image mode: an image file")
    parser.add_argument("--K", help="single-image mode: fx,fy,cx,cy")
    parser.add_argument("--boxes", help="single-image mode: JSON list of {obj_id, bbox, score}")
    parser.add_argument("--method", default="hccepose", help="method name in the CSV file name (no '_')")
    parser.add_argument("--depth", action="store_true",
                        help="RGB-D: use each image's depth/ file (times its depth_scale): 3D-3D RANSAC, fusion "
                             "with the RGB pose, ICP with the dataset's models/; the method gets '-rgbd' (split "
                             "mode)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--runtime", default="torch", choices=RUNTIMES,
                        help="what runs the pose networks: torch, or onnxruntime (checkpoints are exported in "
                             "memory; .onnx files from 'hccepose export' need it) [torch]")
    parser.add_argument("--pnp-threads", dest="pnp_threads", type=positive_int, default=1,
                        help="PnP of this many instances of an image at once (threads) [1]")
    flags.add_arguments(parser.add_argument_group("inference settings (split and --image mode)"),
                         InferenceSettings)
    parser.add_argument("--drop-low-confidence", action="store_true",
                        help="leave poses below --min-confidence out of the results CSV (by default they are "
                             "written with their low score; estimates.jsonl flags them either way)")
    parser.add_argument("--no-coords", action="store_true",
                        help="do not save the coordinate maps (OUT/coords/*.npz, saved by default; what "
                             "`eval --coords` and the report's code maps read), in split and --image mode")
    parser.add_argument("--max-images", type=positive_int, help="process at most this many images (>= 1; "
                                                                 "default all)")
    parser.add_argument("--threads", default="auto", type=_threads,
                        help="CPU threads: auto (the faster of torch's count and one, measured from image to "
                             "image) or a fixed count [auto]")


def _threads(text: str) -> str:
    try:
        parse_threads(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def parse_K(text: str) -> np.ndarray:
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise ValueError(f"--K must be fx,fy,cx,cy (four numbers), got {text!r}") from exc
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0):
        raise ValueError(f"--K: fx, fy must be > 0 and all four finite, got {text!r}")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def settings_from_args(args: argparse.Namespace) -> InferenceSettings:
    """The InferenceSettings of the flags given over the defaults (ConfigError naming a bad value)."""
    return InferenceSettings(**flags.values_from_args(args, InferenceSettings))


def check_args(args: argparse.Namespace) -> None:
    """Everything that can be checked before a checkpoint is loaded (ValueError naming the argument)."""
    settings_from_args(args)
    check_plain_name(args.method, "--method")
    results_filename(args.method, "dataset", "test")  # no '_' in the method
    check_plain_name(args.split, "--split")
    check_device(args.device)
    for path in args.checkpoints:
        if not Path(path).exists():
            raise FileNotFoundError(f"--checkpoints: no such file or folder: {path}")
    if args.detector is not None and not Path(args.detector).exists():
        raise FileNotFoundError(f"--detector: no such file or folder: {args.detector}")
    for name in ("detections", "targets", "image", "boxes"):
        value = getattr(args, name)
        if value is not None and not Path(value).is_file():
            raise FileNotFoundError(f"--{name}: no such file: {value}")
    if args.dataset is not None and not Path(args.dataset).is_dir():
        raise FileNotFoundError(f"--dataset: no such folder: {args.dataset}")


def run(args: argparse.Namespace) -> int:
    check_args(args)
    settings = settings_from_args(args)
    if args.image:
        if not (args.K and args.boxes):
            raise ValueError("single-image mode needs --image, --K and --boxes")
        if args.depth:
            raise ValueError("--depth reads the split's depth/ images (split mode, --dataset); --image mode has no "
                             "depth")
        if args.detector or args.min_score is not None or args.top_k is not None:
            raise ValueError("--detector, --min-score and --top-k are for split mode (--dataset); --image takes "
                             "--boxes")
        summary = predict_image(args.image, parse_K(args.K), load_boxes_file(args.boxes), args.checkpoints,
                                args.out, device=args.device, method=args.method, settings=settings,
                                save_coords=not args.no_coords, runtime=args.runtime,
                                pnp_threads=args.pnp_threads, drop_low_confidence=args.drop_low_confidence)
    else:
        if not args.dataset:
            raise ValueError("give --dataset (split mode) or --image (single-image mode)")
        if not (args.detections or args.gt_boxes or args.detector):
            raise ValueError("give --detections FILE, --detector RUN or --gt-boxes")
        summary = predict_split(args.dataset, args.split, args.checkpoints, args.out, detections=args.detections,
                                gt_boxes=args.gt_boxes, detector=args.detector, min_score=args.min_score,
                                top_k=args.top_k, targets_json=args.targets, method=args.method,
                                device=args.device, settings=settings, save_coords=not args.no_coords,
                                max_images=args.max_images, threads=args.threads, runtime=args.runtime,
                                pnp_threads=args.pnp_threads, depth=args.depth,
                                drop_low_confidence=args.drop_low_confidence)
    t = summary.timings
    stages = ", ".join(f"{k} {v['median_ms']:.1f}" for k, v in t.items()
                       if isinstance(v, dict) and v.get("median_ms") is not None and k != "image")
    print(f"{summary.n_estimates} estimates on {summary.n_images} images ({summary.n_failed_images} skipped); "
          f"median per image {t.get('image', {}).get('median_ms')} ms ({stages} ms)")
    print(f"results: {summary.results_csv}\nsegmentation: {summary.segmentation_json}")
    return 0
