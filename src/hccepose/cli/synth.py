"""``hccepose synth``: write one split of a synthetic BOP dataset."""

from __future__ import annotations

import argparse
import json
import logging

from hccepose.cli import flags
from hccepose.cli._args import fraction, image_side, non_negative_int, positive_int
from hccepose.core.io import check_plain_name
from hccepose.synth.generate import SynthConfig, generate_split


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--models", metavar="MODELS_DIR", help="BOP models/ folder (obj_XXXXXX.ply [+ models_info.json])")
    src.add_argument("--objects", nargs="+", metavar="NAME", help="built-in objects (ids 1, 2, ... in this order)")
    parser.add_argument("--out", required=True, metavar="DATASET", help="dataset folder to write into")
    parser.add_argument("--split", default="train_pbr", type=_split_name,
                        help="split folder name (rgb as .jpg for *_pbr, else .png, unless --rgb-format; "
                        "test* splits also get test_targets_bop19.json) [train_pbr]")
    parser.add_argument("--scenes", type=positive_int, default=1, help="number of scenes (layouts) [1]")
    parser.add_argument("--images-per-scene", type=positive_int, default=10, help="cameras per scene [10]")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="random seed; one seed gives identical files [0]")
    parser.add_argument("--first-scene-id", type=non_negative_int, default=0, help="id of the first scene [0]")
    parser.add_argument("--width", type=image_side, default=640)
    parser.add_argument("--height", type=image_side, default=480)
    parser.add_argument("--obj-ids", type=positive_int, nargs="+", metavar="ID", help="target objects (default: all)")
    parser.add_argument("--targets", type=positive_int, nargs=2, default=(2, 5), metavar=("MIN", "MAX"),
                        help="target instances per scene [2 5]")
    parser.add_argument("--distractors", type=non_negative_int, default=3,
                        help="procedural distractor objects per scene [3]")
    parser.add_argument("--placement", choices=("mixed", "resting"), default="mixed",
                        help="mixed: random orientations on, above and off the plane; resting: every object in a "
                             "stable resting pose on the plane, as physics would drop it [mixed]")
    parser.add_argument("--textures-dir", metavar="DIR", help="images for backgrounds and textures (else procedural)")
    parser.add_argument("--min-visib", type=fraction, default=0.1,
                        help="an image needs a target with at least this visible fraction [0.1]")
    parser.add_argument("--workers", type=positive_int, default=1, help="processes (one scene each at a time) [1]")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing split folder")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    flags.add_arguments(parser, SynthConfig, skip=HAND_WRITTEN)  # every other setting, from its field


#: SynthConfig fields with the hand-written flags above (their own names, types and range messages)
HAND_WRITTEN = ("out", "split", "scenes", "images_per_scene", "seed", "models_dir", "objects", "obj_ids", "width",
                "height", "targets_per_scene", "distractors", "placement", "textures_dir", "min_visib", "workers",
                "overwrite", "progress", "first_scene_id")


def _split_name(text: str) -> str:
    try:
        return check_plain_name(text, "split")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = SynthConfig(
        out=args.out, split=args.split, scenes=args.scenes, images_per_scene=args.images_per_scene, seed=args.seed,
        models_dir=args.models, objects=tuple(args.objects or ()),
        obj_ids=tuple(args.obj_ids) if args.obj_ids else None, width=args.width, height=args.height,
        targets_per_scene=tuple(args.targets), distractors=args.distractors, placement=args.placement,
        textures_dir=args.textures_dir,
        min_visib=args.min_visib, workers=args.workers, first_scene_id=args.first_scene_id,
        overwrite=args.overwrite, progress=not args.no_progress,
        **{k: tuple(v) if isinstance(v, list) else v for k, v in flags.values_from_args(args, SynthConfig).items()
           if k not in HAND_WRITTEN})
    summary = generate_split(cfg)  # SynthError is a RuntimeError: the CLI's one error path reports it
    print(json.dumps(summary.as_dict()))
    return 0
