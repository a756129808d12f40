"""Typed, serialisable configurations (dataclasses) with YAML / TOML load and save.

:class:`TrainConfig` holds every setting of one training run. Field names are the keys of a config file;
an unknown key or a value of the wrong type raises :class:`ConfigError` naming the file and the key. The
network itself is a preset name (``"resnet34"``, ``"effnet-b4"``, ``"small"``) whose sizes, levels and codec
scheme can be overridden here, plus ``network`` for any other ``hccepose.model.network.NetworkConfig`` field
(``backbone``, ``pretrained``, ``aspp_channels``, ``decoder_channels``); this module does not import torch.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

try:  # Python >= 3.11
    import tomllib
except ImportError:  # pragma: no cover - Python 3.10 without tomli
    try:
        import tomli as tomllib
    except ImportError:
        tomllib = None


LR_SCHEDULES = ("constant", "cosine")


class ConfigError(ValueError):
    """A config file or mapping that does not fit its dataclass (names the source and the key)."""


@dataclass
class TrainConfig:
    """Settings of one training run (one network for one object). Defaults follow the paper."""

    # what to train on
    dataset: str = ""
    obj_id: int = 1
    split: str = "train_pbr"
    scenes: list[int] | None = None  # training scenes (None: all scenes of the split except val_scenes)
    out: str = "runs/train"
    # network: a preset, with optional overrides (None keeps the preset's value)
    preset: str = "resnet34"
    input_size: int | None = None
    output_size: int | None = None
    levels: int | None = None
    scheme: str | None = None
    network: dict[str, Any] = field(default_factory=dict)
    # data
    min_visib_fract: float = 0.2
    crop_scale: float = 1.5
    dzi: bool = True
    dzi_shift: float = 0.25
    dzi_scale: tuple[float, float] = (0.75, 1.25)
    augment: bool = True
    augment_p: float = 0.8
    cache_images: bool = False  # keep decoded images in each data-loading process (~1 MB per VGA image)
    # loss (paper Sec. 3.3; defaults from the authors' code)
    gamma: float = 3.0
    sigma: float = 3.0
    window: int = 100
    weighting: str = "h3"
    code_mask: str = "predicted"  # pixels of the code loss: the predicted mask (authors' code) or "gt"
    # optimisation
    batch_size: int = 24
    lr: float = 2e-4
    lr_schedule: str = "constant"  # "constant" | "cosine" (to lr_final_factor * lr at the end of the run)
    lr_final_factor: float = 0.01
    warmup_steps: int = 0  # linear warm-up from lr / warmup_steps
    iterations: int = 50000
    workers: int = 2
    device: str = "auto"  # "auto" | "cpu" | "cuda" | "cuda:N"
    amp: bool = True  # mixed precision: float16 on CUDA, bfloat16 on CPUs with native bf16 (AMX / AVX512-BF16)
    sync_bn: bool = False  # SyncBatchNorm under DDP
    channels_last: bool = True  # NHWC activations (oneDNN / cuDNN convolve them faster: 1.17-1.23x on this CPU)
    seed: int = 0
    minutes: float | None = None  # wall-clock budget; the run stops (and checkpoints) when it is spent
    max_bad_steps: int = 20  # consecutive NaN/inf losses before the run stops
    # validation (held-out split or held-out scenes of the training split; never training images)
    val_split: str | None = None
    val_scenes: list[int] = field(default_factory=list)
    val_interval: int = 1000
    val_max_instances: int = 64
    val_pnp: bool = True  # ADD(-S) through hccepose.pnp.solver.solve_pose
    # logs and checkpoints
    log_interval: int = 10
    checkpoint_interval: int = 500
    tensorboard: bool = True
    progress: bool = True

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError naming the field when a value is out of range."""
        positive = ("batch_size", "iterations", "window", "val_interval", "log_interval", "checkpoint_interval",
                    "max_bad_steps", "val_max_instances")
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.workers < 0:
            raise ConfigError(f"TrainConfig.workers must be >= 0, got {self.workers!r}")
        if not self.lr > 0:
            raise ConfigError(f"TrainConfig.lr must be > 0, got {self.lr!r}")
        if not 0.0 <= self.min_visib_fract <= 1.0:
            raise ConfigError(f"TrainConfig.min_visib_fract must be in [0, 1], got {self.min_visib_fract!r}")
        if not 0.0 <= self.augment_p <= 1.0:
            raise ConfigError(f"TrainConfig.augment_p must be in [0, 1], got {self.augment_p!r}")
        if self.crop_scale <= 0 or len(self.dzi_scale) != 2 or not 0 < self.dzi_scale[0] <= self.dzi_scale[1]:
            raise ConfigError(f"TrainConfig.crop_scale/dzi_scale invalid: {self.crop_scale!r}, {self.dzi_scale!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"TrainConfig.lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if not 0.0 <= self.lr_final_factor <= 1.0:
            raise ConfigError(f"TrainConfig.lr_final_factor must be in [0, 1], got {self.lr_final_factor!r}")
        if self.warmup_steps < 0:
            raise ConfigError(f"TrainConfig.warmup_steps must be >= 0, got {self.warmup_steps!r}")
        if self.weighting not in ("h0", "h1", "h3"):
            raise ConfigError(f"TrainConfig.weighting must be h0, h1 or h3, got {self.weighting!r}")
        if self.minutes is not None and self.minutes <= 0:
            raise ConfigError(f"TrainConfig.minutes must be > 0, got {self.minutes!r}")
        if self.device != "auto" and self.device != "cpu" and not self.device.startswith("cuda"):
            raise ConfigError(f"TrainConfig.device must be auto, cpu, cuda or cuda:N, got {self.device!r}")

    def replace(self, **changes: Any) -> TrainConfig:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/YAML-able dict (tuples become lists)."""
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> TrainConfig:
        return from_dict(cls, data, source)


# ------------------------------------------------------------------------------------------ (de)serialise


def to_dict(cfg: Any) -> dict[str, Any]:
    """A dataclass as a plain dict of JSON types."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check/convert one value against a type hint (the small subset the configs use)."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            if type(None) in args:
                return None
            raise ConfigError(f"{where}: must not be null")
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{where}: bad value {value!r}")
    if hint is Any:
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{where}: expected {len(args)} values, got {value!r}")
            return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        item = args[0] if args else Any
        out = [_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return dict(value)
    raise ConfigError(f"{where}: unsupported field type {hint!r}")


def from_dict(cls: type, data: dict[str, Any], source: str = "config") -> Any:
    """Build dataclass ``cls`` from a mapping; unknown keys and wrong types raise ConfigError naming them."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of settings, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{source}: unknown setting(s) {unknown} for {cls.__name__}; known: {sorted(names)}")
    kwargs = {k: _coerce(v, hints[k], f"{source}: {k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from e


def _toml_value(v: Any, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x, where) for x in v) + "]"
    raise ConfigError(f"cannot write {where}={v!r} to TOML")


def _dump_toml(data: dict[str, Any]) -> str:
    """TOML for a flat mapping with one level of sub-tables (None values are left out: TOML has no null)."""
    lines, tables = [], []
    for k, v in data.items():
        if v is None:
            continue
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v, k)}")
    for name, table in tables:
        lines.append(f"\n[{name}]")
        for k, v in table.items():
            if v is not None:
                if isinstance(v, dict):
                    raise ConfigError(f"cannot write nested table {name}.{k} to TOML")
                lines.append(f"{k} = {_toml_value(v, f'{name}.{k}')}")
    return "\n".join(lines) + "\n"


def read_mapping(path: str | Path) -> dict[str, Any]:
    """The mapping in a .yaml/.yml/.toml/.json file (ConfigError naming the file when it cannot be read)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in (".yaml", ".yml", ".toml", ".json"):
        raise ConfigError(f"config file {path}: unknown format {suffix!r} (use .yaml, .toml or .json)")
    if suffix == ".toml" and tomllib is None:
        raise ConfigError(f"config file {path}: reading TOML needs Python >= 3.11 or the tomli package")
    text = path.read_text()
    try:
        if suffix == ".toml":
            data = tomllib.loads(text)
        elif suffix == ".json":
            data = json.loads(text)
        else:
            data = yaml.safe_load(text) or {}
    except (yaml.YAMLError, ValueError) as e:  # TOMLDecodeError and JSONDecodeError are ValueErrors
        raise ConfigError(f"config file {path} is malformed: {e}") from e
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def load_config(path: str | Path, cls: type = TrainConfig) -> Any:
    """Load a dataclass config from YAML, TOML or JSON (chosen by the suffix)."""
    return from_dict(cls, read_mapping(path), source=str(path))


def save_config(cfg: Any, path: str | Path) -> Path:
    """Write a dataclass config as YAML, TOML or JSON (chosen by the suffix); returns the path."""
    path = Path(path)
    data = to_dict(cfg)
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        text = yaml.safe_dump(data, sort_keys=False)
    elif suffix == ".toml":
        text = _dump_toml(data)
    elif suffix == ".json":
        text = json.dumps(data, indent=2) + "\n"
    else:
        raise ConfigError(f"config file {path}: unknown format {suffix!r} (use .yaml, .toml or .json)")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path
