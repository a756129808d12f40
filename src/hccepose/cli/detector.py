"""``hccepose detector train|predict|eval``: the 2D detector of :mod:`hccepose.detect`.

- ``train --dataset D --out RUN [--obj-ids ...] [--preset cpu|gpu]``: RUN/detector.pt, metrics.jsonl, tb/
  (under ``torchrun`` every process runs this same command: DDP).
- ``predict --dataset D --split S --checkpoint RUN --out dets.json``: the BOP 2023 default-detection JSON
  (scene_id, image_id, category_id, bbox [x, y, w, h], score, time = the image's detection seconds).
- ``eval --dataset D --split S --detections dets.json``: COCO AP, AP50, AP75 overall and per object (printed
  as JSON; ``--out`` writes it too). Plain COCO results need ``--image-map``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time

from hccepose.cli import flags
from hccepose.cli._args import check_device, fraction, positive_int, print_written
from hccepose.train.config import DetectorTrainConfig

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    t = sub.add_parser("train", help="train a detector for the objects of a dataset")
    flags.add_arguments(t, DetectorTrainConfig, skip=("min_visib_fract",))
    # the field's own flag (generated) would be --min-visib-fract: the shorter one stays, the field's is its alias
    t.add_argument("--min-visib", "--min-visib-fract", dest="min_visib_fract", type=fraction,
                   help="instances visible less than this are not targets [0.1, as BOP]")
    t.add_argument("--resume", action="store_true", help="continue from RUN/detector.pt")

    p = sub.add_parser("predict", help="detect on every image of a split; BOP 2023 detection JSON")
    p.add_argument("--dataset", required=True)
    p.add_argument("--split", required=True)
    p.add_argument("--checkpoint", required=True, help="detector run folder or its detector.pt")
    p.add_argument("--out", required=True, help="detections JSON to write")
    p.add_argument("--obj-ids", dest="obj_ids", type=int, nargs="+",
                   help="keep these objects (the detector must know them) [the detector's objects]")
    p.add_argument("--min-score", dest="min_score", type=fraction, default=0.05, help="[0.05]")
    p.add_argument("--top-k", dest="top_k", type=positive_int, help="at most K detections per object and image")
    p.add_argument("--flip", action="store_true",
                   help="also run the mirrored image and average both (better boxes, twice the network time)")
    p.add_argument("--targets", action="store_true",
                   help="BOP19 protocol: only the target images, and per image and object as many detections as "
                        "test_targets_bop19.json's inst_count, best first")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N [cpu]")

    e = sub.add_parser("eval", help="BOP 2D detection (and, with masks, segmentation) AP / AP50 / AP75 of a "
                                     "detection file, overall and per object")
    e.add_argument("--dataset", required=True)
    e.add_argument("--split", required=True)
    e.add_argument("--detections", required=True, help="BOP 2023 detection JSON, or plain COCO results")
    e.add_argument("--image-map", dest="image_map",
                   help="image_id -> (scene_id, im_id) for plain COCO results (see hccepose.detect.files)")
    e.add_argument("--obj-ids", dest="obj_ids", type=int, nargs="+", help="objects scored [all with GT]")
    e.add_argument("--min-visib", dest="min_visib", type=fraction, default=0.1,
                   help="GT visible less than this is ignored (neither hit nor miss) [0.1]")
    e.add_argument("--targets", action="store_true", help="only the images of test_targets_bop19.json")
    e.add_argument("--out", help="also write the scores to this JSON file")


def run(args: argparse.Namespace) -> int:
    return {"train": _train, "predict": _predict, "eval": _eval}[args.action](args)


def _train(args: argparse.Namespace) -> int:
    from hccepose.train.detector import train_detector

    cfg = DetectorTrainConfig.from_dict(flags.values_from_args(args, DetectorTrainConfig), source="command line")
    check_device(cfg.device)
    r = train_detector(cfg, resume=args.resume)
    if int(os.environ.get("RANK", "0")) != 0:  # under torchrun, one summary (rank 0's)
        return 0
    print(json.dumps({"run_dir": str(r.run_dir), "checkpoint": str(r.checkpoint), "steps": r.steps,
                      "status": r.status, "final_loss": r.final_loss, "seconds": round(r.seconds, 1),
                      **({"signal": r.stop_signal} if r.status == "stopped" else {})}))
    print_written(run_folder=r.run_dir, checkpoint=r.checkpoint)
    if r.status == "stopped":
        from hccepose.train.stop import exit_code

        return exit_code(r.stop_signal if r.stop_signal != "peer" else None)
    return 0


def _image_keys(dataset, split: str, targets: bool) -> list[tuple[int, int]]:  # noqa: ANN001
    if targets:
        keys = sorted({(t.scene_id, t.im_id) for t in dataset.test_targets})
        known = {(s.scene_id, i) for s in dataset.split(split).scenes() for i in s.image_ids}
        missing = [k for k in keys if k not in known]
        if missing:
            raise ValueError(f"test_targets_bop19.json names {len(missing)} images that split {split!r} lacks "
                             f"(first: scene {missing[0][0]} image {missing[0][1]})")
        return keys
    return [(s.scene_id, i) for s in dataset.split(split).scenes() for i in s.image_ids]


def _predict(args: argparse.Namespace) -> int:
    from hccepose.bop import BopDataset, save_detections
    from hccepose.core.io import check_plain_name
    from hccepose.detect.files import select_for_targets
    from hccepose.detect.predictor import Detector, detect_split

    check_device(args.device)
    check_plain_name(args.split, "split")
    dataset = BopDataset(args.dataset)
    detector = Detector.from_checkpoint(args.checkpoint, device=args.device, min_score=args.min_score,
                                        top_k=args.top_k, flip=args.flip)
    known = set(dataset.models_info)
    if args.obj_ids:
        detector.check_objects(args.obj_ids)
    elif not known & set(detector.obj_ids):
        raise ValueError(f"{args.checkpoint} detects objects {list(detector.obj_ids)}; {args.dataset} has "
                         f"{sorted(known)}: a detector trained on another dataset")
    wanted = set(args.obj_ids or detector.obj_ids) & known
    split = dataset.split(args.split)
    keys = _image_keys(dataset, args.split, args.targets)
    t0 = time.monotonic()
    dets, empty = detect_split(detector, split, keys, sorted(wanted))
    if args.targets:
        dets = select_for_targets(dets, dataset.test_targets)
    if empty:
        log.warning("%d of %d images have no detection (score >= %g)", empty, len(keys), args.min_score)
    save_detections(args.out, dets)
    print(json.dumps({"out": args.out, "images": len(keys), "detections": len(dets), "images_without": empty,
                      "seconds": round(time.monotonic() - t0, 2)}))
    print_written(detections=args.out)
    return 0


def _eval(args: argparse.Namespace) -> int:
    from hccepose.bop import BopDataset
    from hccepose.core.io import atomic_write_json, check_plain_name
    from hccepose.detect.files import load_any_detections
    from hccepose.evaluate.detections import detection_scores

    check_plain_name(args.split, "split")
    dataset = BopDataset(args.dataset)
    dets = load_any_detections(args.detections, args.image_map)
    keys = _image_keys(dataset, args.split, args.targets)
    scores = detection_scores(dataset.split(args.split), dets, keys, args.obj_ids, args.min_visib)
    scores["detections_file"] = str(args.detections)
    if args.out:
        atomic_write_json(args.out, scores)
    print(json.dumps(scores, indent=2))
    print_written(scores=args.out)
    return 0
