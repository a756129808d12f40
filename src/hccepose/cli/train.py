"""``hccepose train``: train one network for one object on a BOP-format dataset.

Settings come from the defaults of :class:`hccepose.config.TrainConfig`, then ``--config FILE`` (YAML/TOML/
JSON), then the command-line flags (a flag given wins over the file). Under ``torchrun`` every process runs
this same command (DDP)."""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

from hccepose.bop.models_info import load_models_info
from hccepose.cli._args import check_device
from hccepose.config import LR_SCHEDULES, ConfigError, TrainConfig, read_mapping
from hccepose.core.io import check_plain_name

# flag dest -> TrainConfig field (flags left at None do not override the file)
_FLAGS = {"dataset": "dataset", "obj_id": "obj_id", "split": "split", "preset": "preset", "iterations": "iterations",
          "batch_size": "batch_size", "out": "out", "device": "device", "val_split": "val_split",
          "val_scenes": "val_scenes", "scenes": "scenes", "val_interval": "val_interval", "workers": "workers",
          "seed": "seed", "minutes": "minutes", "lr": "lr", "input_size": "input_size", "levels": "levels",
          "scheme": "scheme", "pretrained": None, "amp": "amp", "sync_bn": "sync_bn",
          "checkpoint_interval": "checkpoint_interval", "lr_schedule": "lr_schedule", "warmup_steps": "warmup_steps",
          "cache_images": "cache_images", "channels_last": "channels_last"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("--dataset", help="BOP dataset root (with models/ and the split folders)")
    a("--obj-id", dest="obj_id", type=int, help="object to train on")
    a("--split", help="training split (default train_pbr)")
    a("--scenes", type=int, nargs="+", help="training scene ids (default: all but --val-scenes)")
    a("--preset", choices=("resnet34", "effnet-b4", "small", "lite"),
      help="network preset (default resnet34; small and lite are for CPUs)")
    a("--config", help="YAML/TOML/JSON file of TrainConfig fields (flags override it)")
    a("--iterations", type=int, help="training iterations (steps)")
    a("--batch-size", dest="batch_size", type=int, help="batch size per process (default 24)")
    a("--lr", type=float, help="Adam learning rate (default 2e-4, constant)")
    a("--lr-schedule", dest="lr_schedule", choices=LR_SCHEDULES,
      help="constant, or cosine decay over the run (--iterations or --minutes, whichever ends it) [constant]")
    a("--warmup-steps", dest="warmup_steps", type=int, help="linear learning-rate warm-up steps [0]")
    a("--cache-images", dest="cache_images", action=argparse.BooleanOptionalAction, default=None,
      help="keep decoded images in memory in each data-loading process (about 1 MB per 640x480 image)")
    a("--channels-last", dest="channels_last", action=argparse.BooleanOptionalAction, default=None,
      help="NHWC memory format for the network's activations [on]")
    a("--input-size", dest="input_size", type=int, help="crop size fed to the network (output = half)")
    a("--levels", type=int, help="code levels per coordinate (default 8)")
    a("--scheme", choices=("hcce", "hbce", "cce"), help="coordinate code (default hcce)")
    a("--pretrained", help="local ImageNet weights for the trunk (nothing downloads)")
    a("--out", help="run directory (checkpoints, metrics.jsonl, tb/)")
    a("--resume", action="store_true", help="continue from OUT/last.pt")
    a("--device", help="auto, cpu, cuda or cuda:N")
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--val-split", dest="val_split", help="held-out split for validation")
    g.add_argument("--val-scenes", dest="val_scenes", type=int, nargs="+",
                   help="held-out scenes of the training split for validation")
    a("--val-interval", dest="val_interval", type=int, help="validate every K iterations")
    a("--workers", type=int, help="data loader worker processes (default 2)")
    a("--seed", type=int, help="random seed (default 0)")
    a("--minutes", type=float, help="time budget: stop (and checkpoint) after M minutes")
    a("--checkpoint-interval", dest="checkpoint_interval", type=int, help="write last.pt every N iterations")
    a("--amp", action=argparse.BooleanOptionalAction, default=None,
      help="mixed precision: float16 on CUDA, bfloat16 on CPUs with AMX or AVX512-BF16 (default on)")
    a("--sync-bn", dest="sync_bn", action=argparse.BooleanOptionalAction, default=None,
      help="SyncBatchNorm under DDP")
    a("--no-progress", dest="no_progress", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """TrainConfig from defaults <- --config file <- flags (ConfigError naming what is wrong)."""
    data = dict(read_mapping(args.config)) if getattr(args, "config", None) else {}
    for dest, name in _FLAGS.items():
        value = getattr(args, dest, None)
        if value is None:
            continue
        if dest == "pretrained":
            data["network"] = {**data.get("network", {}), "pretrained": value}
        else:
            data[name] = value
    if getattr(args, "no_progress", False):
        data["progress"] = False
    cfg = TrainConfig.from_dict(data, source=args.config or "command line")
    if not cfg.dataset:
        raise ConfigError("no dataset: give --dataset DIR (or 'dataset' in the config file)")
    return cfg


def check_args(cfg: TrainConfig, args: argparse.Namespace) -> None:
    """What can be checked before the data is indexed and the network built (ValueError naming the argument)."""
    check_device(None if cfg.device == "auto" else cfg.device)
    if not Path(cfg.dataset).is_dir():
        raise FileNotFoundError(f"--dataset: no such folder: {cfg.dataset}")
    check_plain_name(cfg.split, "--split")
    if cfg.val_split:
        check_plain_name(cfg.val_split, "--val-split")
    info_path = Path(cfg.dataset) / "models" / "models_info.json"
    if cfg.obj_id is not None and info_path.is_file():
        infos = load_models_info(info_path)  # validated once here (diameter, sizes, symmetries)
        if cfg.obj_id not in infos:
            raise ValueError(f"--obj-id {cfg.obj_id}: not an object of {info_path} (it has {sorted(infos)})")
    pretrained = getattr(args, "pretrained", None)
    if pretrained is not None and not Path(pretrained).is_file():
        raise FileNotFoundError(f"--pretrained: no such file: {pretrained}")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = config_from_args(args)  # ConfigError is a ValueError: the CLI's one error path reports it
    check_args(cfg, args)
    from hccepose.train.loop import train

    result = train(cfg, resume=bool(args.resume))
    summary = {"run_dir": str(result.run_dir), "status": result.status, "steps": result.steps,
               "final_loss": result.final_loss, "best_score": result.best_score,
               "last": str(result.last_checkpoint), "best": str(result.best_checkpoint) if result.best_checkpoint
               else None, "seconds": round(result.seconds, 1), "skipped_steps": result.skipped_steps}
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(summary))
    return 0 if result.status in ("completed", "time_budget") else 1
