"""Sharded synthesis scales across processes: one ``hccepose synth`` of ``--scenes`` scenes against the same split
written as ``--shards`` shards (``synth --shard K/N``) run at once, one process each, then ``synth-merge``.
Prints one JSON object: the wall times, the speed-up and whether the merged split's files equal the
single run's byte for byte (the raster path).

    python benchmarks/shard_scaling.py [--scenes 4] [--images-per-scene 10] [--shards 2]
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def synth_command(out: Path, args: argparse.Namespace, shard: str | None = None) -> list[str]:
    cmd = [sys.executable, "-m", "hccepose.cli", "synth", "--objects", "drill", "--out", str(out), "--split",
           "train_pbr", "--scenes", str(args.scenes), "--images-per-scene", str(args.images_per_scene), "--seed",
           "1", "--no-progress"]
    return cmd + (["--shard", shard] if shard else [])


def same_tree(a: Path, b: Path) -> bool:
    """Every file under ``a`` exists under ``b`` with the same bytes, and the other way round (the owner
    markers aside: they list what each run wrote)."""
    from hccepose.core.io import OWNED_MARKER

    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name != OWNED_MARKER)
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file() and p.name != OWNED_MARKER)
    return files_a == files_b and all(filecmp.cmp(a / f, b / f, shallow=False) for f in files_a)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--images-per-scene", type=int, default=10)
    ap.add_argument("--shards", type=int, default=2)
    args = ap.parse_args()
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "check": True}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        subprocess.run(synth_command(root / "one", args), **quiet)
        one_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        procs = [subprocess.Popen(synth_command(root / "shards", args, f"{k}/{args.shards}"),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                 for k in range(1, args.shards + 1)]
        codes = [p.wait() for p in procs]
        shards_s = time.perf_counter() - t0
        if any(codes):
            raise SystemExit(f"a shard failed: exit codes {codes}")
        subprocess.run([sys.executable, "-m", "hccepose.cli", "synth-merge", str(root / "shards"), "--out",
                        str(root / "merged"), "--split", "train_pbr"], **quiet)
        identical = same_tree(root / "one", root / "merged")
    print(json.dumps({"scenes": args.scenes, "images_per_scene": args.images_per_scene, "shards": args.shards,
                      "cpu_count": os.cpu_count(), "one_process_s": round(one_s, 1),
                      "shards_at_once_s": round(shards_s, 1), "speedup": round(one_s / shards_s, 2),
                      "merged_equals_one_run": identical}, indent=1))


if __name__ == "__main__":
    main()
