"""``hccepose eval``: score a BOP results CSV."""

from __future__ import annotations

import argparse
import json

from hccepose.cli._args import print_written
from hccepose.evaluate.api import estimates_path, evaluate_results, write_scores


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="BOP dataset folder")
    parser.add_argument("--split", default="test", help="split folder name (default: test)")
    parser.add_argument("--results", required=True, help="BOP results CSV (METHOD_DATASET-SPLIT.csv)")
    parser.add_argument("--segmentation", help="COCO-style segmentation JSON of predicted masks")
    parser.add_argument("--coords", help="coordinate-maps folder: PRED_DIR/coords, which `hccepose predict` "
                                         "writes by default (not with --no-coords); adds coordinate accuracy")
    parser.add_argument("--targets", help="test_targets_bop19.json (default: the dataset's, else from the GT)")
    parser.add_argument("--no-vsd", action="store_true", help="skip VSD (no depth images); AR = mean(MSSD, MSPD)")
    parser.add_argument("--out", default="scores.json", help="where to write the scores JSON")


def run(args: argparse.Namespace) -> int:
    scores = evaluate_results(
        args.dataset, args.split, args.results, segmentation_json=args.segmentation, coords_dir=args.coords,
        targets_json=args.targets, with_vsd=not args.no_vsd,
    )
    write_scores(args.out, scores)
    summary = {k: scores[k] for k in ("bop19", "add_s", "adi", "coords", "segm") if k in scores}
    print(json.dumps(summary, indent=2))
    print(f"scores written to {args.out}")
    print_written(scores=args.out, per_estimate_scores=estimates_path(args.out) if estimates_path(args.out).is_file()
                  else None)
    return 0
