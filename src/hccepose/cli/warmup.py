"""``hccepose warmup``: compile the numba kernels into numba's cache once (the README's install runs it), so that
the first ``predict`` / ``synth`` / ``train`` of a fresh install loads them instead of compiling."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--parts", default="render,pnp,rgbd",
                        help="comma-separated kernels to compile: render (synth, training labels), pnp "
                             "(predict), rgbd (predict --depth) [render,pnp,rgbd]")


def run(args: argparse.Namespace) -> int:
    from hccepose.inference.warmup import PARTS

    parts = tuple(p.strip() for p in args.parts.split(",") if p.strip())
    unknown = [p for p in parts if p not in PARTS]
    if not parts or unknown:
        raise ValueError(f"--parts: {args.parts!r} names no known part; choose from {','.join(PARTS)}")
    from hccepose.inference.warmup import compile_kernels

    def on_part(i: int, part: str, seconds: float | None) -> None:
        if seconds is None:
            print(f"[{i + 1}/{len(parts)}] {part} kernels: compiling (a fresh install: up to a minute each) ...",
                  flush=True)
        else:
            print(f"[{i + 1}/{len(parts)}] {part} kernels ready in {seconds:.1f} s", flush=True)

    seconds = compile_kernels(parts, on_part)
    print("numba kernels compiled or loaded from the cache: " + ", ".join(f"{k} {v:.1f} s" for k, v in
                                                                          seconds.items()))
    return 0
