"""The ``hccepose`` command. Each subcommand lives beside the code it drives, in a module that defines
``add_arguments(parser)`` and ``run(args) -> int``; this file only wires them together (imported lazily so
that ``hccepose --help`` is fast)."""

from __future__ import annotations

import argparse
import importlib
import os
import pickle
import struct
import sys
import zipfile

from hccepose.cli.flags import command_text, flag_name
from hccepose.core.errors import ConfigError, HccePoseError, IncompleteSplitError
from hccepose.core.threads import prefer_passive_waiting

# subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "synth": ("hccepose.cli.synth", "write a synthetic BOP dataset from meshes or built-in objects"),
    "synth-merge": ("hccepose.cli.synth_merge", "join the shards of a synthetic split (synth --shard K/N) into one "
                    "split"),
    "check": ("hccepose.cli.check", "validate a BOP dataset folder: summary and every problem found"),
    "models": ("hccepose.cli.models", "write a BOP models/ folder (with models_info.json) from meshes"),
    "train": ("hccepose.cli.train", "train one network for one object"),
    "detector": ("hccepose.cli.detector", "train / run / score the 2D detector (boxes for predict)"),
    "predict": ("hccepose.cli.predict", "estimate poses on a split or an image; BOP results CSV"),
    "track": ("hccepose.cli.track", "poses for every frame of a video, a frames folder or a camera, tracked"),
    "export": ("hccepose.cli.export", "write a trained pose network as an ONNX file (for --runtime onnxruntime)"),
    "warmup": ("hccepose.cli.warmup", "compile the numba kernels into numba's cache (once, after installing)"),
    "eval": ("hccepose.cli.evaluate", "score a results CSV: BOP19 AR, ADD(-S), coordinates, segmentation"),
    "report": ("hccepose.cli.report", "write an HTML report for a prediction folder"),
    "score": ("hccepose.cli.score", "detect, predict (detections, GT boxes, RGB-D), eval and report a split, as the "
              "demo does"),
    "demo": ("hccepose.cli.demo", "the whole pipeline on a built-in object: synth, train, predict, eval, report"),
    "ablate": ("hccepose.cli.ablate", "the paper's ablations over several seeds, with bootstrap intervals and "
               "paired tests"),
}


#: what bad input can raise, turned into the one-line error (exit 2): the project's own errors, ValueError and
#: OSError (files), and the errors of a truncated or corrupt file. Anything else (a KeyError or RuntimeError deep in
#: the code) is a bug and keeps its traceback.
BAD_INPUT_ERRORS: tuple[type[BaseException], ...] = (
    HccePoseError, ValueError, OSError, MemoryError, pickle.UnpicklingError, zipfile.BadZipFile, struct.error,
    EOFError,
)


def _message(exc: BaseException) -> str:
    """One line: the exception's text (a ConfigError's field named as its flag), else its type."""
    text = exc.render(flag_name) if isinstance(exc, ConfigError) else str(exc)
    if isinstance(exc, IncompleteSplitError):
        text += f"; complete it with: {command_text(exc.command, exc.settings)}"
    text = " ".join(text.split())  # one line
    if isinstance(exc, MemoryError):
        text = f"out of memory ({text or 'the requested size is too large'})"
    elif isinstance(exc, (pickle.UnpicklingError, zipfile.BadZipFile, struct.error, EOFError)):
        text = f"unreadable file ({type(exc).__name__}: {text or 'truncated'})"
    return text or type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; the only place where exceptions become ``hccepose CMD: error: ...`` (exit 2;
    ``HCCEPOSE_DEBUG=1`` keeps the traceback). Ctrl-C exits 130 without a traceback."""
    argv = sys.argv[1:] if argv is None else list(argv)
    prefer_passive_waiting()  # before any subcommand imports torch (core.threads says why)
    parser = argparse.ArgumentParser(prog="hccepose", description="HccePose(BF) 6D pose estimation.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module_name)
        if argv and argv[0] == name:
            importlib.import_module(module_name).add_arguments(p)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: usage error (2) or --help (0), already printed
        return exc.code if isinstance(exc.code, int) else 2
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except KeyboardInterrupt:
        print(f"hccepose {args.command}: interrupted", file=sys.stderr)
        return 130
    except BAD_INPUT_ERRORS as exc:  # bad input: one clear line (HCCEPOSE_DEBUG=1 for the trace)
        if os.environ.get("HCCEPOSE_DEBUG"):
            raise
        print(f"hccepose {args.command}: error: {_message(exc)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
