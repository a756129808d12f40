"""``hccepose report``: an HTML report for a prediction folder."""

from __future__ import annotations

import argparse

from hccepose.cli._args import non_negative_int, print_written
from hccepose.core.io import check_plain_name
from hccepose.report.page import write_report

DESCRIPTION = (
    "write an HTML report for a prediction folder: PRED_DIR is the --out folder of `hccepose predict` (with "
    "run.json), scored by `hccepose eval`, not a training run directory; the training runs are found through "
    "the checkpoints listed in PRED_DIR/run.json and their metrics.jsonl"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.add_argument("pred_dir", metavar="PRED_DIR",
                        help="prediction folder written by `hccepose predict --out` (not a training run directory)")
    parser.add_argument("--scores", help="scores JSON from `hccepose eval` (default: PRED_DIR/scores.json, "
                                         "else PRED_DIR/../scores.json)")
    parser.add_argument("--dataset", help="BOP dataset folder (default: from PRED_DIR/run.json)")
    parser.add_argument("--split", help="split folder name (default: from PRED_DIR/run.json)")
    parser.add_argument("--out", help="output folder (default: PRED_DIR/report)")
    parser.add_argument("--samples", type=non_negative_int, default=6,
                        help="best + worst estimates to show (default: 6)")


def run(args: argparse.Namespace) -> int:
    if args.split is not None:
        check_plain_name(args.split, "split")
    index = write_report(args.pred_dir, scores_path=args.scores, dataset=args.dataset, split=args.split,
                         out_dir=args.out, samples=args.samples)
    print(f"report written to {index}")
    print_written(report_folder=index.parent, report=index)
    return 0
