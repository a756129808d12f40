"""``hccepose ablate``: the paper's ablations (codec, loss weighting, correspondence strategy and PnP threshold)
over several seeds, with 95 % intervals and paired tests; cached and resumable (:mod:`hccepose.ablate`)."""

from __future__ import annotations

import argparse
import logging

from hccepose.ablate.runner import AblationConfig, run_ablation
from hccepose.cli import flags

#: AblationConfig fields whose flags are written by hand (every other field's flag is generated): ``dataset`` is
#: required (no default); ``studies`` keeps its flag ``--study`` and takes one comma-separated word (also under
#: ``--studies``)
HAND_WRITTEN = ("dataset", "studies")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    help_of = {f.name: f.metadata["help"] for f in AblationConfig.__dataclass_fields__.values()}
    parser.add_argument("--dataset", required=True, help=help_of["dataset"])
    parser.add_argument("--study", "--studies", dest="studies", default="all", help=f"{help_of['studies']} [all]")
    flags.add_arguments(parser, AblationConfig, skip=HAND_WRITTEN)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("hccepose.ablate").setLevel(logging.INFO)  # the runner's progress lines
    values = flags.values_from_args(args, AblationConfig)  # the hand-written flags' dests are their fields' names
    if str(values.get("val_split", "")).lower() == "none":  # --val-split none: train without validation
        values["val_split"] = None
    summary = run_ablation(AblationConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}))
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
