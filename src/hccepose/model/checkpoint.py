"""The checkpoint: one typed record (:class:`Checkpoint`) of a trained network and what running or resuming it needs.

One schema, written and read here only: training saves it (``RUN_DIR/last.pt``, ``best.pt``: the names are
:mod:`hccepose.model.checkpoint_files`'s, re-exported here) and resumes from
it, inference loads it (:func:`load_checkpoint`, :func:`build_model`) without importing the trainer.

On disk a checkpoint is a ``torch.save``'d dict of tensors and plain Python values (loaded with
``weights_only=True``: no code runs). Keys: ``format`` (``"hccepose-checkpoint"``), ``version``, ``obj_id``,
``network`` (the NetworkConfig fields), ``model_info`` (the object's models_info.json entry,
:meth:`ModelInfo.to_dict`), ``scheme``, ``levels``, ``decode_levels``, ``crop_scale``, ``config`` (the
TrainConfig as a dict), ``model`` (the weights), ``step``, ``best_score``, ``best_key``, ``val``, and for
resuming ``optimizer``, ``scaler``, ``loss`` (the loss's histogram buffers), ``rng`` (one state per rank),
``nan_streak``, ``world_size``. Version 1 (before the typed record) stored ``model_info`` with ``min_xyz`` /
``size_xyz`` lists; it still loads.

A network for several objects (``hccepose train --shared``) is a :class:`SharedCheckpoint` (its own format tag:
per-object readers refuse it by name); :func:`load_any_checkpoint` reads either kind.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from hccepose.core.io import atomic_write
from hccepose.core.model_info import ModelInfo
from hccepose.model.checkpoint_files import BEST_CHECKPOINT, LAST_CHECKPOINT, find_checkpoint  # noqa: F401 (here too)
from hccepose.model.network import NetworkConfig, build_network
from hccepose.model.shared import DEFAULT_CONDITIONING, SharedCodeNetwork
from hccepose.model.torch_files import read_torch_file

CHECKPOINT_FORMAT = "hccepose-checkpoint"
CHECKPOINT_VERSION = 2  # 2: model_info as the models_info.json entry (ModelInfo.to_dict); 1: min_xyz / size_xyz
SHARED_FORMAT = "hccepose-shared-checkpoint"  # one network for several objects (SharedCheckpoint)
SHARED_VERSION = 1


@dataclass
class ResumeState:
    """What continuing a run needs beyond the weights: optimiser, AMP scaler and loss-buffer state dicts, one
    RNG state per rank (``{"torch", "python"[, "cuda"]}``), the run of non-finite steps and the world size."""

    optimizer: dict[str, Any]
    scaler: dict[str, Any]
    loss: dict[str, Any]
    rng: list[dict[str, Any]]
    nan_streak: int = 0
    world_size: int = 1


class _NetworkShape:
    """The codec and sizes a checkpoint's network was built with (its ``network``: a NetworkConfig)."""

    network: NetworkConfig

    @property
    def scheme(self) -> str:
        return self.network.scheme

    @property
    def levels(self) -> int:
        return self.network.levels

    @property
    def input_size(self) -> int:
        return self.network.input_size

    @property
    def output_size(self) -> int:
        return self.network.output_size


@dataclass(eq=False)
class Checkpoint(_NetworkShape):
    """A trained network for one object (see the module docstring for the file's keys).

    ``network``: the NetworkConfig it was built with (its ``pretrained`` path is not used to rebuild it);
    ``config``: the TrainConfig as a plain dict; ``decode_levels``: decode from the first that many code
    levels (None: all); ``best_key``: (score, 5 % coordinate accuracy, -loss) of the best validation so far;
    ``val``: the last validation metrics; ``source``: where it was read from (for error messages)."""

    network: NetworkConfig
    obj_id: int
    info: ModelInfo
    weights: dict[str, torch.Tensor]
    crop_scale: float = 1.5
    decode_levels: int | None = None
    config: dict[str, Any] = dataclasses.field(default_factory=dict)
    step: int = 0
    best_score: float | None = None
    best_key: list[float] | None = None
    val: dict[str, float] | None = None
    resume: ResumeState | None = None
    version: int = CHECKPOINT_VERSION
    source: str = "checkpoint"

    def to_dict(self) -> dict[str, Any]:
        """The dict :func:`save_checkpoint` writes (current version)."""
        state: dict[str, Any] = {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "step": int(self.step),
            "obj_id": int(self.obj_id), "config": self.config, "network": dataclasses.asdict(self.network),
            "model_info": self.info.to_dict(), "scheme": self.scheme, "levels": self.levels,
            "crop_scale": float(self.crop_scale), "model": self.weights, "best_score": self.best_score,
            "best_key": self.best_key, "val": self.val, "decode_levels": self.decode_levels,
        }
        state.update(_resume_fields(self.resume))
        return state

    @classmethod
    def from_dict(cls, raw: dict[str, Any], source: str = "checkpoint") -> Checkpoint:
        """Parse a loaded checkpoint dict (version 1 or 2). ValueError naming ``source`` when it is not one."""
        if isinstance(raw, dict) and raw.get("format") == SHARED_FORMAT:
            raise ValueError(f"checkpoint {source}: a shared network of objects {raw.get('obj_ids')} (trained with "
                             f"the shared setting), not one object's; read it with load_any_checkpoint (predict and "
                             f"the Estimator take it as it is)")
        if not isinstance(raw, dict) or raw.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"checkpoint {source}: not an hccepose checkpoint (missing format tag)")
        version = raw.get("version", 1)
        if version not in (1, CHECKPOINT_VERSION):
            raise ValueError(f"checkpoint {source}: format version {version!r} is not one this code reads "
                             f"(1..{CHECKPOINT_VERSION})")
        try:
            resume = _resume_state(raw)
            weights = _weights(raw)
            decode_levels = raw.get("decode_levels")
            return cls(network=NetworkConfig(**raw["network"]), obj_id=int(raw["obj_id"]),
                       info=ModelInfo.from_dict(raw["model_info"]), weights=weights,
                       crop_scale=float(raw["crop_scale"]),
                       decode_levels=None if decode_levels is None else int(decode_levels),
                       config=dict(raw["config"]), step=int(raw["step"]), best_score=raw.get("best_score"),
                       best_key=raw.get("best_key"), val=raw.get("val"), resume=resume, version=int(version),
                       source=source)
        except KeyError as e:
            raise ValueError(f"checkpoint {source}: missing field {e}") from e
        except (TypeError, ValueError, AttributeError) as e:
            raise ValueError(f"checkpoint {source}: invalid field ({e})") from e


def _resume_state(raw: dict[str, Any]) -> ResumeState | None:
    """The resume fields of a checkpoint dict (None when it holds none)."""
    if "optimizer" not in raw:
        return None
    return ResumeState(optimizer=raw["optimizer"], scaler=raw["scaler"], loss=raw["loss"], rng=list(raw["rng"]),
                       nan_streak=int(raw.get("nan_streak", 0)), world_size=int(raw.get("world_size", 1)))


def _resume_fields(resume: ResumeState | None) -> dict[str, Any]:
    if resume is None:
        return {}
    return {"optimizer": resume.optimizer, "scaler": resume.scaler, "loss": resume.loss, "rng": resume.rng,
            "nan_streak": int(resume.nan_streak), "world_size": int(resume.world_size)}


def _weights(raw: dict[str, Any]) -> dict[str, torch.Tensor]:
    weights = raw["model"]
    if not isinstance(weights, dict):
        raise TypeError(f"'model' holds a {type(weights).__name__}, not a state_dict")
    return weights


@dataclass(eq=False)
class SharedCheckpoint(_NetworkShape):
    """A trained network for several objects (``hccepose train --obj-ids ... --shared``).

    On disk: ``format`` (``"hccepose-shared-checkpoint"``), ``version``, ``obj_ids`` (the network's object
    order: object ``obj_ids[k]`` is its index k), ``conditioning`` (:data:`hccepose.model.shared.CONDITIONINGS`),
    ``network``, ``model_info`` and ``decode_levels`` (lists in ``obj_ids`` order: each object keeps its own
    models_info box, symmetries and decode levels), ``crop_scale``, ``config``, ``model``, ``step``,
    ``best_score``, ``best_key``, ``val`` and the resume fields of :class:`Checkpoint` (``loss``: the
    :class:`~hccepose.model.shared.SharedLoss` buffers, one error window per object)."""

    network: NetworkConfig
    obj_ids: list[int]
    infos: dict[int, ModelInfo]
    weights: dict[str, torch.Tensor]
    conditioning: str = DEFAULT_CONDITIONING
    crop_scale: float = 1.5
    decode_levels: dict[int, int | None] = dataclasses.field(default_factory=dict)
    config: dict[str, Any] = dataclasses.field(default_factory=dict)
    step: int = 0
    best_score: float | None = None
    best_key: list[float] | None = None
    val: dict[str, float] | None = None
    resume: ResumeState | None = None
    version: int = SHARED_VERSION
    source: str = "checkpoint"

    def __post_init__(self) -> None:
        self.obj_ids = [int(i) for i in self.obj_ids]
        if not self.obj_ids or len(set(self.obj_ids)) != len(self.obj_ids):
            raise ValueError(f"checkpoint {self.source}: obj_ids must be distinct ids, got {self.obj_ids}")
        if set(self.infos) != set(self.obj_ids):
            raise ValueError(f"checkpoint {self.source}: model_info for objects {sorted(self.infos)}, but obj_ids "
                             f"are {self.obj_ids}")

    def to_dict(self) -> dict[str, Any]:
        """The dict :func:`save_checkpoint` writes."""
        return {
            "format": SHARED_FORMAT, "version": SHARED_VERSION, "step": int(self.step), "obj_ids": list(self.obj_ids),
            "conditioning": self.conditioning, "config": self.config, "network": dataclasses.asdict(self.network),
            "model_info": [self.infos[i].to_dict() for i in self.obj_ids],
            "decode_levels": [self.decode_levels.get(i) for i in self.obj_ids], "scheme": self.scheme,
            "levels": self.levels, "crop_scale": float(self.crop_scale), "model": self.weights,
            "best_score": self.best_score, "best_key": self.best_key, "val": self.val,
        } | _resume_fields(self.resume)

    @classmethod
    def from_dict(cls, raw: dict[str, Any], source: str = "checkpoint") -> SharedCheckpoint:
        """Parse a loaded shared-checkpoint dict; ValueError naming ``source`` when it is not one."""
        if not isinstance(raw, dict) or raw.get("format") != SHARED_FORMAT:
            raise ValueError(f"checkpoint {source}: not a shared hccepose checkpoint (format tag "
                             f"{raw.get('format') if isinstance(raw, dict) else None!r})")
        if raw.get("version") != SHARED_VERSION:
            raise ValueError(f"checkpoint {source}: shared format version {raw.get('version')!r} is not one this "
                             f"code reads ({SHARED_VERSION})")
        try:
            ids = [int(i) for i in raw["obj_ids"]]
            infos, levels = list(raw["model_info"]), list(raw["decode_levels"])
            if len(infos) != len(ids) or len(levels) != len(ids):
                raise ValueError(f"{len(ids)} obj_ids but {len(infos)} model_info and {len(levels)} decode_levels")
            return cls(network=NetworkConfig(**raw["network"]), obj_ids=ids,
                       infos={i: ModelInfo.from_dict(m) for i, m in zip(ids, infos)}, weights=_weights(raw),
                       conditioning=str(raw["conditioning"]), crop_scale=float(raw["crop_scale"]),
                       decode_levels={i: None if v is None else int(v) for i, v in zip(ids, levels)},
                       config=dict(raw["config"]), step=int(raw["step"]), best_score=raw.get("best_score"),
                       best_key=raw.get("best_key"), val=raw.get("val"), resume=_resume_state(raw), source=source)
        except KeyError as e:
            raise ValueError(f"checkpoint {source}: missing field {e}") from e
        except (TypeError, ValueError, AttributeError) as e:
            raise ValueError(f"checkpoint {source}: invalid field ({e})") from e


def save_checkpoint(ckpt: Checkpoint | SharedCheckpoint, path: str | Path) -> Path:
    """Write ``ckpt`` to ``path`` atomically (:func:`hccepose.core.io.atomic_write`: a temporary file beside it,
    fsynced, then ``os.replace``d), so that a killed run leaves the previous file or the new one, never half."""
    state = ckpt.to_dict()
    return atomic_write(path, lambda tmp: torch.save(state, tmp))


def load_checkpoint(path: str | Path) -> Checkpoint:
    """The :class:`Checkpoint` in ``path`` (tensors on the CPU). FileNotFoundError when the file does not exist;
    ValueError naming the file when it is corrupt, truncated, not an hccepose checkpoint or lacks a field."""
    return Checkpoint.from_dict(read_torch_file(path), source=str(path))


def build_model(ckpt: Checkpoint, device: str | torch.device = "cpu") -> nn.Module:
    """The checkpoint's network with its weights, in eval mode on ``device`` (its ``pretrained`` file is not
    read: the weights replace it). ValueError naming the checkpoint when the weights do not fit the network."""
    model = build_network(dataclasses.replace(ckpt.network, pretrained=None))
    try:
        model.load_state_dict(ckpt.weights)
    except RuntimeError as e:
        raise ValueError(f"checkpoint {ckpt.source}: weights do not fit its network ({e})") from e
    return model.to(device).eval()


def load_any_checkpoint(path: str | Path) -> Checkpoint | SharedCheckpoint:
    """The one-object :class:`Checkpoint` or the :class:`SharedCheckpoint` in ``path``, as its format tag says
    (the errors of :func:`load_checkpoint`)."""
    raw = read_torch_file(path)
    if isinstance(raw, dict) and raw.get("format") == SHARED_FORMAT:
        return SharedCheckpoint.from_dict(raw, source=str(path))
    return Checkpoint.from_dict(raw, source=str(path))


def build_shared_model(ckpt: SharedCheckpoint, device: str | torch.device = "cpu") -> SharedCodeNetwork:
    """The shared network of ``ckpt`` with its weights, in eval mode on ``device``. ValueError naming the
    checkpoint when its conditioning is unknown or the weights do not fit."""
    try:
        model = SharedCodeNetwork(dataclasses.replace(ckpt.network, pretrained=None), len(ckpt.obj_ids),
                                  ckpt.conditioning)
        model.load_state_dict(ckpt.weights)
    except (RuntimeError, ValueError) as e:
        raise ValueError(f"checkpoint {ckpt.source}: weights do not fit its shared network ({e})") from e
    return model.to(device).eval()


def load_network(path: str | Path, device: str | torch.device = "cpu") -> tuple[nn.Module, Checkpoint]:
    """:func:`load_checkpoint` then :func:`build_model`."""
    ckpt = load_checkpoint(path)
    return build_model(ckpt, device), ckpt
