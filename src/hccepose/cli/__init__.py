"""The ``hccepose`` command. Each subcommand lives beside the code it drives, in a module that defines
``add_arguments(parser)`` and ``run(args) -> int``; this file only wires them together (imported lazily so
that ``hccepose --help`` is fast)."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "synth": ("hccepose.cli.synth", "write a synthetic BOP dataset from meshes or built-in objects"),
    "models": ("hccepose.cli.models", "write a BOP models/ folder (with models_info.json) from meshes"),
    "train": ("hccepose.cli.train", "train one network for one object"),
    "predict": ("hccepose.cli.predict", "estimate poses on a split or an image; BOP results CSV"),
    "eval": ("hccepose.cli.evaluate", "score a results CSV: BOP19 AR, ADD(-S), coordinates, segmentation"),
    "report": ("hccepose.cli.report", "write an HTML report for a prediction folder"),
    "demo": ("hccepose.cli.demo", "the whole pipeline on a built-in object: synth, train, predict, eval, report"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="hccepose", description="HccePose(BF) 6D pose estimation.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module_name)
        if argv and argv[0] == name:
            importlib.import_module(module_name).add_arguments(p)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except (ValueError, OSError, KeyError) as exc:  # bad input: one clear line (HCCEPOSE_DEBUG=1 for the trace)
        if os.environ.get("HCCEPOSE_DEBUG"):
            raise
        print(f"hccepose {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
