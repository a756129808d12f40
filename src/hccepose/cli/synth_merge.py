"""``hccepose synth-merge SHARD... --out DATASET``: the finished shards of one split (``synth --shard K/N``)
joined into one split (:mod:`hccepose.synth.merge`)."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from hccepose.synth.shards import shard_folders


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("shards", nargs="+", metavar="SHARD",
                        help="shard folders (OUT/shard-K-of-N of synth --shard), or the folder holding them")
    parser.add_argument("--out", required=True, metavar="DATASET", help="dataset folder to write the split into")
    parser.add_argument("--split", help="split name (must be the shards'; default: theirs)")
    parser.add_argument("--allow-missing", dest="allow_missing", action="store_true",
                        help="merge even when some of the N shards are not given")


def run(args: argparse.Namespace) -> int:
    from hccepose.synth.merge import merge_shards

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    folders: list[Path] = []
    for given in args.shards:
        inside = shard_folders(given)  # a folder of shards stands for all the shards in it
        folders += inside if inside and not (Path(given) / "shard.json").is_file() else [Path(given)]
    summary = merge_shards(folders, args.out, split=args.split, allow_missing=args.allow_missing)
    print(json.dumps(summary.as_dict()))
    return 0
