"""``hccepose predict``: poses for a BOP split (or one image) -> BOP results CSV, segmentation JSON, timings.

Boxes: ``--gt-boxes`` (the oracle), ``--detections FILE``, or ``--detector RUN`` (the detector runs here, image by
image, before the pose networks). Every flag but the image mode's inputs (``--image``, ``--K``, ``--boxes``) is
generated from :class:`hccepose.inference.config.PredictConfig` (its inference settings' too: ``--strategy``,
``--iterations``, ``--threshold-px``, ...); ``--no-coords`` skips the coordinate maps."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hccepose.cli import flags
from hccepose.cli._args import print_written
from hccepose.inference.boxes import load_boxes_file
from hccepose.inference.config import PredictConfig
from hccepose.inference.predict import predict_image, predict_split

#: the flags that must be given (a PredictConfig without them is valid for a library call with an Estimator)
REQUIRED = ("--checkpoints", "--out")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    flags.add_arguments(parser, PredictConfig)
    for action in parser._actions:
        if any(option in REQUIRED for option in action.option_strings):
            action.required = True
    parser.add_argument("--image", help="single-image mode: an image file")
    parser.add_argument("--K", help="single-image mode: fx,fy,cx,cy")
    parser.add_argument("--boxes", help="single-image mode: JSON list of {obj_id, bbox, score}")


def parse_K(text: str) -> np.ndarray:
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise ValueError(f"--K must be fx,fy,cx,cy (four numbers), got {text!r}") from exc
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0):
        raise ValueError(f"--K: fx, fy must be > 0 and all four finite, got {text!r}")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def config_from_args(args: argparse.Namespace) -> PredictConfig:
    """The PredictConfig of the flags given over the defaults (ConfigError naming a bad value's setting)."""
    return PredictConfig.from_dict(flags.values_from_args(args, PredictConfig), source="")


def _image_mode(args: argparse.Namespace, cfg: PredictConfig) -> tuple[np.ndarray, list]:
    """The image mode's camera and boxes, after its checks (ValueError naming the flags)."""
    if not (args.K and args.boxes):
        raise ValueError("single-image mode needs --image, --K and --boxes")
    for name in ("image", "boxes"):
        if not Path(getattr(args, name)).is_file():
            raise FileNotFoundError(f"--{name}: no such file: {getattr(args, name)}")
    if cfg.depth:
        raise ValueError("--depth reads the split's depth/ images (split mode, --dataset); --image mode has no "
                         "depth")
    if cfg.detector or cfg.min_score is not None or cfg.top_k is not None:
        raise ValueError("--detector, --min-score and --top-k are for split mode (--dataset); --image takes "
                         "--boxes")
    return parse_K(args.K), load_boxes_file(args.boxes)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.image:
        K, boxes = _image_mode(args, cfg)
        summary = predict_image(args.image, K, boxes, cfg)
    else:
        if not cfg.dataset:
            raise ValueError("give --dataset (split mode) or --image (single-image mode)")
        if not (cfg.detections or cfg.gt_boxes or cfg.detector):
            raise ValueError("give --detections FILE, --detector RUN or --gt-boxes")
        summary = predict_split(cfg)
    t = summary.timings
    stages = ", ".join(f"{k} {v['median_ms']:.1f}" for k, v in t.items()
                       if isinstance(v, dict) and v.get("median_ms") is not None and k != "image")
    median = t.get("image", {}).get("median_ms")
    median_text = "n/a" if median is None else f"{median:.1f}"
    print(f"{summary.n_estimates} estimates on {summary.n_images} images ({summary.n_failed_images} skipped); "
          f"median per image {median_text} ms ({stages} ms)")
    out = Path(cfg.out)
    print_written(prediction_folder=out, results=summary.results_csv, segmentation=summary.segmentation_json,
                  run_record=out / "run.json" if (out / "run.json").is_file() else None)
    return 0
