"""``hccepose ablate``: the paper's ablations (codec, loss weighting, correspondence strategy and PnP threshold)
over several seeds, with 95 % intervals and paired tests; cached and resumable (:mod:`hccepose.ablate`)."""

from __future__ import annotations

import argparse
import logging

from hccepose.ablate.arms import STUDIES
from hccepose.ablate.runner import AblationConfig, run_ablation


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = AblationConfig(dataset="")
    parser.add_argument("--dataset", required=True, help="BOP dataset root (models/, the training, validation and "
                                                         "scored splits)")
    parser.add_argument("--obj-id", type=int, default=d.obj_id, help=f"object [{d.obj_id}]")
    parser.add_argument("--study", default="all",
                        help=f"all, or one or more of {', '.join(STUDIES)} (comma-separated) [all]")
    parser.add_argument("--seeds", type=int, default=d.seeds, help=f"training seeds per network [{d.seeds}]")
    parser.add_argument("--first-seed", type=int, default=d.first_seed, help="the first seed [0]")
    parser.add_argument("--out", default=d.out, help=f"output folder [{d.out}]")
    scale = parser.add_argument_group("scale (default: the paper's, for GPUs; --recipe cpu for a laptop)")
    scale.add_argument("--recipe", default=d.recipe, help="training recipe: paper (resnet34, 256 px, 8 levels, "
                                                          "50,000 steps) or cpu (lite, 64 px, 4 levels) [paper]")
    scale.add_argument("--preset", help="network preset over the recipe's (resnet34, effnet-b4, small, lite)")
    scale.add_argument("--input-size", type=int, help="network input size over the recipe's")
    scale.add_argument("--levels", type=int, help="code levels over the recipe's")
    scale.add_argument("--batch-size", type=int, help="batch size over the recipe's")
    length = scale.add_mutually_exclusive_group()
    length.add_argument("--iterations", type=int, help="training steps per network (default: the recipe's)")
    length.add_argument("--minutes", type=float,
                        help="the training time of all networks together: a short timed probe sets the steps "
                             "per network (the same for every arm)")
    data = parser.add_argument_group("data and scoring")
    data.add_argument("--train-split", default=d.train_split, help=f"[{d.train_split}]")
    data.add_argument("--val-split", default=d.val_split,
                      help=f"validation during training (the decode levels are chosen there); none: no validation "
                           f"[{d.val_split}]")
    data.add_argument("--split", default=d.split, help=f"the split predicted and scored [{d.split}]")
    data.add_argument("--detections", help="a detection file of the scored split (default: GT boxes, so that the "
                                           "arms differ only in the pose stage)")
    data.add_argument("--checkpoints", nargs="+", metavar="FILE",
                      help="--study strategy only: run it on these trained networks (one per seed) instead of "
                           "training HCCE-h3 networks")
    data.add_argument("--no-vsd", action="store_true", help="score without VSD (AR = mean of MSSD and MSPD)")
    data.add_argument("--replicates", type=int, default=d.replicates, help=f"bootstrap replicates [{d.replicates}]")
    run = parser.add_argument_group("running")
    run.add_argument("--device", default=d.device, help="auto, cpu, cuda [auto]")
    run.add_argument("--jobs", type=int,
                     help="units (a network and seed) run at once, each in its own process (default: one per "
                          "visible GPU, else 1)")
    run.add_argument("--threads", default=d.threads,
                     help="CPU threads of each training and prediction: a count (repeatable) or auto [auto]")
    run.add_argument("--resume", action="store_true", help="continue trainings that stopped after a checkpoint")
    run.add_argument("--fresh", action="store_true", help="remove --out first (only a folder ablate made)")
    run.add_argument("--progress", action="store_true", help="progress bars of training and prediction")
    run.add_argument("--report-only", action="store_true",
                     help="only rewrite ablation.json, ablation.md and the page from what --out holds (a stopped "
                          "or running ablation: the arms and seeds finished so far)")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    cfg = AblationConfig(
        dataset=args.dataset, out=args.out, obj_id=args.obj_id, studies=args.study, seeds=args.seeds,
        first_seed=args.first_seed, recipe=args.recipe, preset=args.preset, input_size=args.input_size,
        levels=args.levels, batch_size=args.batch_size, iterations=args.iterations, minutes=args.minutes,
        train_split=args.train_split, val_split=None if str(args.val_split).lower() == "none" else args.val_split,
        split=args.split, detections=args.detections,
        checkpoints=tuple(args.checkpoints) if args.checkpoints else None, device=args.device, jobs=args.jobs,
        threads=args.threads,
        vsd=not args.no_vsd, replicates=args.replicates, resume=args.resume, fresh=args.fresh,
        progress=args.progress, report_only=args.report_only)
    summary = run_ablation(cfg)
    print(summary_text(summary))
    return 0 if summary["complete"] else 1


def summary_text(summary: dict) -> str:
    """Per study, the arms' ADD(-S) and AR with intervals, and the verdicts against the paper's orderings."""
    def pct(v):  # noqa: ANN001, ANN202
        return f"{100 * v:.1f}"

    steps = "given networks" if summary["iterations"] is None else f"{summary['iterations']} steps per network"
    lines = [f"\n{steps}, seeds {summary['seeds']}, "
             f"{summary['instances']} test instances"]
    for study, block in summary["studies"].items():
        lines.append(f"{study}:")
        for r in block["arms"]:
            if r["add_s"] is None:
                lines.append(f"  {r['name']:<8} (no seed finished)")
                continue
            a, b = r["add_s"], r["ar"]
            lines.append(f"  {r['name']:<8} ADD(-S) {pct(a['mean'])} [{pct(a['ci95'][0])}, {pct(a['ci95'][1])}]  "
                         f"AR {pct(b['mean'])} [{pct(b['ci95'][0])}, {pct(b['ci95'][1])}]  paper "
                         f"{'-' if r['paper'] is None else r['paper']}")
        for c in block["comparisons"]:
            if c["paper_diff"] is not None:
                lines.append(f"  {c['a']} - {c['b']}: ADD(-S) {c['add_s']['verdict']}, AR {c['ar']['verdict']}")
    lines.append(f"ablation.json, ablation.md and {summary.get('report')}"
                 + ("" if summary["complete"] else f"; INCOMPLETE: {len(summary['missing'])} arm-seeds missing"))
    return "\n".join(lines)
