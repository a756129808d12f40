"""``hccepose export``: a trained pose network as one ONNX file (dynamic batch; decoding settings, codec, object
info and crop settings in its metadata), optionally int8-quantised; ``predict --runtime onnxruntime`` runs it.
``--detector RUN``: the 2D detector's network likewise (``predict --detector FILE.onnx`` runs it)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", help="a pose checkpoint file or run directory (best.pt)")
    which.add_argument("--detector", metavar="RUN", help="a detector run folder or detector.pt")
    parser.add_argument("--out", required=True, help="the ONNX file to write (.onnx)")
    parser.add_argument("--int8", nargs="?", const="dynamic", choices=("dynamic", "static"),
                        help="also quantise to int8 with onnxruntime: dynamic (weights only; slower than float32 "
                             "on CPUs) or static (activations too, calibrated on --calibration's crops: faster on "
                             "CPUs with int8 instructions) [dynamic]; the accuracy cost is in the README")
    parser.add_argument("--calibration", metavar="DATASET",
                        help="--int8 static: a BOP dataset whose --calibration-split GT boxes give the crops")
    parser.add_argument("--calibration-split", default="val",
                        help="the split to calibrate on (never the test split) [val]")
    parser.add_argument("--calibration-crops", type=int, default=64,
                        help="crops (pose network) or images (--detector) to calibrate on [64]")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out file")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix != ".onnx":
        raise ValueError(f"--out must end in .onnx, got {args.out}")
    if out.exists() and not args.overwrite:
        raise FileExistsError(f"--out: {out} exists (give --overwrite to replace it)")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"--out: no such folder: {out.parent}")
    if args.int8 == "static" and args.calibration is None:
        raise ValueError("--int8 static needs --calibration DATASET (its --calibration-split GT crops)")
    if args.calibration is not None and args.int8 != "static":
        raise ValueError("--calibration is for --int8 static")
    if args.calibration is not None and not Path(args.calibration).is_dir():
        raise FileNotFoundError(f"--calibration: no such dataset folder: {args.calibration}")
    if args.calibration_crops < 1:
        raise ValueError(f"--calibration-crops must be >= 1, got {args.calibration_crops}")
    if args.detector is not None:
        return _export_detector(args, out)
    from hccepose.inference.estimator import resolve_checkpoint
    from hccepose.model.checkpoint import load_checkpoint
    from hccepose.model.export import export_pose_network, pose_metadata, quantize_int8, quantize_int8_static

    ckpt = load_checkpoint(resolve_checkpoint(args.checkpoint))
    data = export_pose_network(ckpt, None if args.int8 else out)
    if args.int8 == "dynamic":
        data = quantize_int8(data, out)
    elif args.int8 == "static":
        from hccepose.inference.calibrate import calibration_crops

        crops = calibration_crops(args.calibration, args.calibration_split, ckpt.obj_id, ckpt.input_size,
                                  ckpt.crop_scale, args.calibration_crops)
        data = quantize_int8_static(data, crops, out)
    meta = pose_metadata(ckpt)
    int8 = f", int8 {args.int8}" if args.int8 else ""
    print(f"wrote {out} ({len(data) / 1e6:.1f} MB{int8}): object {meta['obj_id']}, "
          f"{meta['network']['backbone']} {meta['input_size']} -> {meta['output_size']}, "
          f"{meta['scheme']} {json.dumps(meta['levels'])} levels (decode {meta['decode_levels'] or 'all'})")
    return 0


def _export_detector(args: argparse.Namespace, out: Path) -> int:
    if args.int8 == "dynamic":
        raise ValueError("--int8 dynamic is for pose networks (--checkpoint); the detector takes --int8 static")
    from hccepose.detect.export import export_detector, quantize_detector_static

    data = export_detector(args.detector, None if args.int8 else out)
    if args.int8 == "static":
        from hccepose.inference.calibrate import calibration_images

        images = calibration_images(args.calibration, args.calibration_split, args.calibration_crops)
        data = quantize_detector_static(data, images, out)
    print(f"wrote {out} ({len(data) / 1e6:.1f} MB{', int8 static' if args.int8 else ''}): the detector of "
          f"{args.detector}")
    return 0
