"""``hccepose score``: detect, predict three ways (the detections, GT boxes, RGB-D), eval and report a split, as
the demo does (:mod:`hccepose.pipeline`)."""

from __future__ import annotations

import argparse
import json
import logging

from hccepose.cli import flags
from hccepose.cli._args import print_written
from hccepose.pipeline import ScoreConfig, run_scoring


def add_arguments(parser: argparse.ArgumentParser) -> None:
    flags.add_arguments(parser, ScoreConfig)  # one flag per setting, from its field


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    summary = run_scoring(ScoreConfig(**flags.values_from_args(args, ScoreConfig)))
    scores = summary.pop("scores_dict")

    def f(v) -> str:  # noqa: ANN001
        return "n/a" if v is None else f"{v:.3f}"

    d = scores["detector"]
    print(f"detector: AP {f(d.get('AP'))} (modal boxes), amodal AP {f((d.get('bbox_amodal') or {}).get('AP'))}")
    for name, block in (("detections", scores), ("GT boxes (oracle)", scores["oracle_gt_boxes"]),
                        ("RGB-D", scores.get("rgbd"))):
        if block is not None:
            print(f"{name}: BOP19 AR {f(block['bop19']['AR'])}, ADD(-S) 0.1d "
                  f"{f(block.get('add_s', {}).get('recall_0.1d'))}")
    print(json.dumps(summary))
    print_written(detections=summary["detections"], scores=summary["scores"], report=summary["report"],
                  **{k: v for k, v in summary.items() if k.startswith("predictions_")})
    return 0
