"""``hccepose synth``: write one split of a synthetic BOP dataset."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from hccepose.cli import flags
from hccepose.cli._args import print_written
from hccepose.synth.generate import SPLIT_COMPLETE_FILE, SynthConfig, generate_split

#: SynthConfig fields whose flags are written by hand below (every other field's flag is generated): ``out`` is
#: required (no default); ``models_dir`` and ``objects`` are the two sources, exactly one of them required (a
#: mutually exclusive group), ``models_dir`` spelt ``--models``; ``targets_per_scene`` keeps its short ``--targets``
#: (each also answers to the field's own flag name)
HAND_WRITTEN = ("out", "models_dir", "objects", "targets_per_scene")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    help_of = {f.name: f.metadata["help"] for f in SynthConfig.__dataclass_fields__.values()}
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--models", "--models-dir", dest="models_dir", metavar="MODELS_DIR", help=help_of["models_dir"])
    src.add_argument("--objects", nargs="+", metavar="NAME", help=help_of["objects"])
    parser.add_argument("--out", required=True, metavar="DATASET", help=help_of["out"])
    parser.add_argument("--targets", "--targets-per-scene", dest="targets_per_scene", type=int, nargs=2,
                        metavar=("MIN", "MAX"), help=f"{help_of['targets_per_scene']} [2 5]")
    flags.add_arguments(parser, SynthConfig, skip=HAND_WRITTEN)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    values = flags.values_from_args(args, SynthConfig)  # the hand-written flags' dests are their fields' names
    cfg = SynthConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})
    summary = generate_split(cfg)  # SynthError is a RuntimeError: the CLI's one error path reports it
    print(json.dumps(summary.as_dict()))
    root = Path(cfg.out)
    targets = root / "test_targets_bop19.json"
    print_written(dataset=root, split=root / cfg.split, models=root / "models",
                  test_targets=targets if cfg.is_test and targets.is_file() else None,
                  completion_record=root / cfg.split / SPLIT_COMPLETE_FILE)
    return 0
