"""``hccepose train``: train one network for one object on a BOP-format dataset.

Settings come from the defaults of :class:`hccepose.config.TrainConfig`, then ``--recipe NAME`` (``cpu``: the
demo's laptop settings), then ``--config FILE`` (YAML/TOML/JSON, sectioned or flat), then the command-line
flags (a flag given wins). Every setting has a flag, generated from the config's fields. Under ``torchrun``
every process runs this same command (DDP)."""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

from hccepose import config
from hccepose.bop.models_info import load_models_info
from hccepose.cli._args import check_device
from hccepose.config import ConfigError, TrainConfig, read_mapping
from hccepose.core.io import check_plain_name


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--recipe", choices=sorted(config.RECIPES),
                        help="a named set of settings under --config and the flags: cpu (the demo's laptop "
                             "settings: lite network, 4,800 steps) or paper (the defaults)")
    parser.add_argument("--config", help="YAML/TOML/JSON file of TrainConfig settings (flags override it)")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    config.add_arguments(parser, TrainConfig)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """TrainConfig from defaults <- --recipe <- --config file <- flags (ConfigError naming what is wrong)."""
    data = config.recipe(args.recipe) if getattr(args, "recipe", None) else {}
    if getattr(args, "config", None):
        data = config.merge(config.nest(TrainConfig, data, "--recipe"),
                            config.nest(TrainConfig, read_mapping(args.config), args.config))
    data = config.merge(config.nest(TrainConfig, data, "settings"), config.values_from_args(args, TrainConfig))
    cfg = TrainConfig.from_dict(data, source=args.config or "command line")
    if not cfg.data.dataset:
        raise ConfigError("no dataset: give --dataset DIR (or 'dataset' in the config file)")
    return cfg


def check_args(cfg: TrainConfig) -> None:
    """What can be checked before the data is indexed and the network built (ValueError naming the argument)."""
    check_device(None if cfg.run.device == "auto" else cfg.run.device)
    if not Path(cfg.data.dataset).is_dir():
        raise FileNotFoundError(f"--dataset: no such folder: {cfg.data.dataset}")
    check_plain_name(cfg.data.split, "--split")
    if cfg.validation.val_split:
        check_plain_name(cfg.validation.val_split, "--val-split")
    info_path = Path(cfg.data.dataset) / "models" / "models_info.json"
    if info_path.is_file():
        infos = load_models_info(info_path)  # validated once here (diameter, sizes, symmetries)
        if cfg.data.obj_id not in infos:
            raise ValueError(f"--obj-id {cfg.data.obj_id}: not an object of {info_path} (it has {sorted(infos)})")
    pretrained = cfg.network.pretrained
    if pretrained is not None and not Path(pretrained).is_file():
        raise FileNotFoundError(f"--pretrained: no such file: {pretrained}")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = config_from_args(args)  # ConfigError is a ValueError: the CLI's one error path reports it
    check_args(cfg)
    from hccepose.train.loop import train

    result = train(cfg, resume=bool(args.resume))
    summary = {"run_dir": str(result.run_dir), "status": result.status, "steps": result.steps,
               "final_loss": result.final_loss, "best_score": result.best_score,
               "last": str(result.last_checkpoint), "best": str(result.best_checkpoint) if result.best_checkpoint
               else None, "seconds": round(result.seconds, 1), "skipped_steps": result.skipped_steps}
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(summary))
    return 0 if result.status in ("completed", "time_budget") else 1
