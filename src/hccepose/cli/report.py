"""``hccepose report``: an HTML report for a prediction folder."""

from __future__ import annotations

import argparse
import sys

from hccepose.report.page import write_report


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("pred_dir", metavar="PRED_DIR", help="folder written by `hccepose predict --out`")
    parser.add_argument("--scores", help="scores JSON from `hccepose eval` (default: PRED_DIR/scores.json, "
                                         "else PRED_DIR/../scores.json)")
    parser.add_argument("--dataset", help="BOP dataset folder (default: from PRED_DIR/run.json)")
    parser.add_argument("--split", help="split folder name (default: from PRED_DIR/run.json)")
    parser.add_argument("--out", help="output folder (default: PRED_DIR/report)")
    parser.add_argument("--samples", type=int, default=6, help="best + worst estimates to show (default: 6)")


def run(args: argparse.Namespace) -> int:
    try:
        index = write_report(args.pred_dir, scores_path=args.scores, dataset=args.dataset, split=args.split,
                             out_dir=args.out, samples=args.samples)
    except (FileNotFoundError, ValueError) as exc:
        print(f"hccepose report: error: {exc}", file=sys.stderr)
        return 2
    print(f"report written to {index}")
    return 0
