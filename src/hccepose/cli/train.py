"""``hccepose train``: train one network for one object on a BOP-format dataset, or with ``--obj-ids all|1,5,8``
one per object into ``--out RUNS/obj_XXXXXX`` (:mod:`hccepose.train.objects`: sequential on a CPU or one GPU,
one process per GPU when several are visible, resumable per object, ``RUNS/summary.json``), or with
``--obj-ids ... --shared`` one network for all of them into ``--out RUN`` (:mod:`hccepose.train.shared`).

Settings come from the defaults of :class:`hccepose.train.config.TrainConfig`, then ``--recipe NAME`` (``cpu``: the
demo's laptop settings), then ``--config FILE`` (YAML/TOML/JSON, sectioned or flat), then the command-line
flags (a flag given wins; :func:`hccepose.train.config.compose`). Every setting has a flag, generated from the
config's fields. Under ``torchrun`` every process runs this same command (DDP)."""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING

from hccepose.bop.models_info import load_models_info
from hccepose.cli import flags
from hccepose.cli._args import check_device, print_written
from hccepose.config import ConfigError
from hccepose.core.io import check_plain_name
from hccepose.model.names import CONDITIONINGS, DEFAULT_CONDITIONING
from hccepose.train.config import RECIPES, TrainConfig, compose
from hccepose.train.stop import exit_code

if TYPE_CHECKING:
    from hccepose.train.loop import TrainResult

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--recipe", choices=sorted(RECIPES),
                        help="a named set of settings under --config and the flags: cpu (the demo's laptop "
                             "settings: lite network, 4,800 steps) or paper (the defaults)")
    parser.add_argument("--config", help="YAML/TOML/JSON file of TrainConfig settings (flags override it)")
    parser.add_argument("--resume", action="store_true",
                        help="continue from OUT/last.pt (with --obj-ids: skip finished objects, continue the others)")
    parser.add_argument("--obj-ids", metavar="all|ID,ID,...",
                        help="train one network per object (every object of models_info.json, or the listed "
                             "ids) into --out/obj_XXXXXX, with a summary in --out/summary.json; replaces --obj-id")
    parser.add_argument("--shared", nargs="?", const=DEFAULT_CONDITIONING, choices=CONDITIONINGS, metavar="HOW",
                        help="with --obj-ids: ONE network for all the listed objects into --out ('film': the "
                             "decoder conditioned on the object, or 'heads': per-object output heads on one trunk) "
                             "[film]")
    flags.add_arguments(parser, TrainConfig)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """TrainConfig from defaults <- --recipe <- --config file <- flags (ConfigError naming what is wrong)."""
    cfg = compose(getattr(args, "recipe", None), getattr(args, "config", None),
                  flags.values_from_args(args, TrainConfig), source="command line")
    if not cfg.data.dataset:
        raise ConfigError("no dataset: give --dataset DIR (or 'dataset' in the config file)")
    return cfg


def check_args(cfg: TrainConfig) -> None:
    """What can be checked before the data is indexed and the network built (ValueError naming the argument)."""
    check_device(None if cfg.run.device == "auto" else cfg.run.device)
    if not Path(cfg.data.dataset).is_dir():
        raise FileNotFoundError(f"--dataset: no such folder: {cfg.data.dataset}")
    check_plain_name(cfg.data.split, "data.split")
    if cfg.validation.val_split:
        check_plain_name(cfg.validation.val_split, "validation.val_split")
    info_path = Path(cfg.data.dataset) / "models" / "models_info.json"
    if info_path.is_file():
        infos = load_models_info(info_path)  # validated once here (diameter, sizes, symmetries)
        if cfg.data.obj_id not in infos:
            raise ValueError(f"--obj-id {cfg.data.obj_id}: not an object of {info_path} (it has {sorted(infos)})")
    pretrained = cfg.network.pretrained
    if pretrained is not None and not Path(pretrained).is_file():
        raise FileNotFoundError(f"--pretrained: no such file: {pretrained}")


def run_objects(args: argparse.Namespace, cfg: TrainConfig) -> int:
    """``--obj-ids``: every listed object, one run folder each; prints the summary; 0 when all finished."""
    from hccepose.train.objects import parse_obj_ids, train_objects

    if getattr(args, "obj_id", None) is not None:
        raise ValueError("give either --obj-id (one object) or --obj-ids (several), not both")
    if os.environ.get("WORLD_SIZE", "1") != "1":
        raise ValueError("--obj-ids runs one process per GPU itself; start it without torchrun")
    info_path = Path(cfg.data.dataset) / "models" / "models_info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"--obj-ids: {info_path} not found (it lists the dataset's objects)")
    obj_ids = parse_obj_ids(args.obj_ids, list(load_models_info(info_path)))
    check_args(cfg.replace(obj_id=obj_ids[0]))
    summary = train_objects(cfg, obj_ids, cfg.run.out, resume=bool(args.resume))
    print(json.dumps({k: summary[k] for k in ("obj_ids", "devices", "counts", "finished", "seconds")}
                     | {"summary": str(Path(cfg.run.out) / "summary.json")}))
    return 0 if summary["finished"] else 1


def run_shared(args: argparse.Namespace, cfg: TrainConfig) -> int:
    """``--obj-ids ... --shared``: one network for the listed objects in ``--out`` (DDP under torchrun)."""
    from hccepose.train.objects import parse_obj_ids
    from hccepose.train.shared import train_shared

    if getattr(args, "obj_id", None) is not None:
        raise ValueError("give either --obj-id (one object) or --obj-ids with --shared (several), not both")
    info_path = Path(cfg.data.dataset) / "models" / "models_info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"--obj-ids: {info_path} not found (it lists the dataset's objects)")
    obj_ids = parse_obj_ids(args.obj_ids, list(load_models_info(info_path)))
    check_args(cfg.replace(obj_id=obj_ids[0]))
    return _report(train_shared(cfg, obj_ids, args.shared, resume=bool(args.resume)),
                   {"obj_ids": obj_ids, "shared": args.shared})


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = config_from_args(args)  # ConfigError is a ValueError: the CLI's one error path reports it
    if getattr(args, "shared", None) and not getattr(args, "obj_ids", None):
        raise ValueError("--shared trains one network for several objects: give them with --obj-ids all|1,2,3")
    if getattr(args, "shared", None):
        return run_shared(args, cfg)
    if getattr(args, "obj_ids", None):
        return run_objects(args, cfg)
    check_args(cfg)
    from hccepose.train.loop import train

    return _report(train(cfg, resume=bool(args.resume)))


def _report(result: TrainResult, extra: dict | None = None) -> int:
    """Print a run's one-line JSON summary (rank 0); 0 when it completed or reached its time budget."""
    summary = {**result.summary(), **(extra or {})}
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(summary))
        metrics = Path(result.run_dir) / "metrics.jsonl"
        print_written(run_folder=result.run_dir, last_checkpoint=result.last_checkpoint,
                      best_checkpoint=result.best_checkpoint, metrics=metrics if metrics.is_file() else None)
    if result.status == "stopped":
        return exit_code(result.stop_signal if result.stop_signal != "peer" else None)
    return 0 if result.status in ("completed", "time_budget") else 1
