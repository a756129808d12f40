"""The detector's checkpoint file: ``RUN/detector.pt``, written atomically (a temporary file beside it, fsynced,
then ``os.replace``d: :func:`hccepose.core.io.atomic_write`), read with ``weights_only=True``.

Contents: ``format`` ("hccepose-detector"), ``version``, ``config`` (the :class:`DetectorConfig` as a dict: it
names the obj_ids and the preset), ``model`` (state_dict), ``optimizer`` (or None), ``step``, ``status``
("running" | "completed" | "time_budget") and ``meta`` (dataset, split, training settings).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from hccepose.core.io import atomic_write
from hccepose.detect.network import DetectorConfig
from hccepose.model.torch_files import read_torch_file

CHECKPOINT_NAME = "detector.pt"
FORMAT = "hccepose-detector"
VERSION = 1


def checkpoint_path(path: str | Path) -> Path:
    """A run folder (-> its detector.pt) or a checkpoint file."""
    path = Path(path)
    return path / CHECKPOINT_NAME if path.is_dir() else path


def save_detector_checkpoint(path: str | Path, model: nn.Module, cfg: DetectorConfig, step: int,
                             status: str = "completed", optimizer: dict | None = None,
                             meta: dict | None = None) -> Path:
    """Write a detector checkpoint atomically; returns its path."""
    state = {"format": FORMAT, "version": VERSION, "config": cfg.to_dict(), "model": model.state_dict(),
             "optimizer": optimizer, "step": int(step), "status": status, "meta": meta or {}}
    return atomic_write(path, lambda tmp: torch.save(state, tmp))


def load_detector_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a detector checkpoint (a run folder or the file); ``config`` comes back as a DetectorConfig.
    FileNotFoundError / ValueError naming the file when it is missing, broken or not a detector's."""
    path = checkpoint_path(path)
    raw = read_torch_file(path, "detector checkpoint")
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise ValueError(f"{path} is not a detector checkpoint (no format {FORMAT!r}; a pose network's checkpoint "
                         f"is for the predict command's checkpoints)")
    if raw.get("version") != VERSION:
        raise ValueError(f"{path}: detector checkpoint version {raw.get('version')!r}, this program reads {VERSION}")
    for key in ("config", "model", "step"):
        if key not in raw:
            raise ValueError(f"{path}: detector checkpoint has no {key!r}")
    try:
        raw["config"] = DetectorConfig.from_dict(raw["config"])
    except (TypeError, KeyError, ValueError) as e:
        raise ValueError(f"{path}: bad detector config ({e})") from e
    raw["path"] = path
    return raw
