"""``hccepose demo``: the whole pipeline on a built-in object."""

from __future__ import annotations

import argparse
import logging

from hccepose.cli import flags
from hccepose.demo import DemoConfig, run_demo


def add_arguments(parser: argparse.ArgumentParser) -> None:
    flags.add_arguments(parser, DemoConfig)  # one flag per setting, from its field


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    run_demo(DemoConfig(**flags.values_from_args(args, DemoConfig)))
    return 0
