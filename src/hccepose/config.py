"""Typed, serialisable settings: nested dataclasses with one validator, one (de)serialiser and CLI flags
generated from the fields.

:class:`TrainConfig` holds every setting of one training run in sections (``data``, ``network``, ``loss``,
``optim``, ``validation``, ``run``); :class:`InferenceSettings` those of the Estimator. Each leaf field carries
its constraints and help text in its metadata (:func:`setting`); :func:`validate` checks them all, and
:func:`add_arguments` turns every leaf into a command-line flag (``--batch-size`` for ``optim.batch_size``), so a
setting cannot exist without its flag. Leaf names are unique across a config's sections, so a flat mapping
(the format of configs and checkpoints written before the sections existed) still loads: each key goes to the
section that has it. An unknown key or a value of the wrong type raises :class:`ConfigError` naming the source
and the key. This module does not import torch.
"""

from __future__ import annotations

import argparse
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
SCHEDULE_CLOCKS = ("steps", "time")
PRESETS = ("resnet34", "effnet-b4", "small", "lite")
SCHEMES = ("hcce", "hbce", "cce")
WEIGHTINGS = ("h0", "h1", "h3")
CODE_MASKS = ("predicted", "gt")
STRATEGIES = ("f", "b", "bf", "bfu")
REFINE_ERRORS = ("object", "image")


class ConfigError(ValueError):
    """A config file or mapping that does not fit its dataclass (names the source and the key)."""


def setting(default: Any = dataclasses.MISSING, *, help: str, choices: tuple | None = None,  # noqa: A002
            min: float | None = None, max: float | None = None, above: float | None = None,  # noqa: A002
            default_factory: Any = dataclasses.MISSING, flag: bool = True) -> Any:
    """A dataclass field with its help text and constraints: ``choices``, ``min`` / ``max`` (inclusive),
    ``above`` (exclusive lower bound). ``flag=False`` keeps it out of the command line (a mapping, say)."""
    meta = {"help": help, "choices": choices, "min": min, "max": max, "above": above, "flag": flag}
    if default_factory is not dataclasses.MISSING:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


# ------------------------------------------------------------------------------------------------ sections


@dataclass
class DataSettings:
    """What to train on and how crops are made from it."""

    dataset: str = setting("", help="BOP dataset root (with models/ and the split folders)")
    obj_id: int = setting(1, help="object to train on", min=0)
    split: str = setting("train_pbr", help="training split")
    scenes: list[int] | None = setting(None, help="training scene ids (default: all but --val-scenes)")
    min_visib_fract: float = setting(0.2, help="instances less visible than this are not trained on", min=0, max=1)
    crop_scale: float = setting(1.5, help="square crop side over the box's longer side", above=0)
    dzi: bool = setting(True, help="dynamic zoom-in: jitter the crop's centre and scale")
    dzi_shift: float = setting(0.25, help="DZI: largest centre shift, as a fraction of the box", min=0)
    dzi_scale: tuple[float, float] = setting((0.75, 1.25), help="DZI: range of the crop's scale factor", above=0)
    augment: bool = setting(True, help="colour and blur augmentation")
    augment_p: float = setting(0.8, help="probability of the colour chain per crop", min=0, max=1)
    cache_images: bool = setting(False, help="keep decoded images in memory in each data-loading process "
                                             "(about 1 MB per 640x480 image)")
    workers: int = setting(2, help="data-loading processes (0: in the training process)", min=0)


@dataclass
class NetworkSettings:
    """The network: a preset, with optional overrides (None keeps the preset's value)."""

    preset: str = setting("resnet34", help="network preset (small and lite are for CPUs)", choices=PRESETS)
    input_size: int | None = setting(None, help="crop size fed to the network (output = half)", min=8)
    output_size: int | None = setting(None, help="output size (default: half the input)", min=4)
    levels: int | None = setting(None, help="code levels per coordinate (the preset's: 8)", min=1, max=16)
    scheme: str | None = setting(None, help="coordinate code (the preset's: hcce)", choices=SCHEMES)
    pretrained: str | None = setting(None, help="local ImageNet weights for the trunk (nothing downloads)")
    channels_last: bool = setting(True, help="NHWC memory format for the network's activations")
    overrides: dict[str, Any] = setting(default_factory=dict, flag=False,
                                        help="any other NetworkConfig field (backbone, widths, aspp_channels, ...)")


@dataclass
class LossSettings:
    """The hierarchical loss (paper Sec. 3.3; defaults from the authors' code)."""

    gamma: float = setting(3.0, help="histogram weighting: exponent", min=0)
    sigma: float = setting(3.0, help="histogram weighting: smoothing", min=0)
    window: int = setting(100, help="histogram weighting: steps in the error histogram", min=1)
    weighting: str = setting("h3", help="per-level loss weights from the error histograms", choices=WEIGHTINGS)
    code_mask: str = setting("predicted", help="pixels of the code loss: the predicted mask (authors' code) or "
                                               "the GT mask", choices=CODE_MASKS)


@dataclass
class OptimSettings:
    """Optimisation and the length of the run."""

    batch_size: int = setting(24, help="batch size per process", min=1)
    lr: float = setting(2e-4, help="Adam learning rate", above=0)
    lr_schedule: str = setting("constant", help="constant, or cosine decay to lr_final_factor * lr at the end",
                               choices=LR_SCHEDULES)
    lr_final_factor: float = setting(0.01, help="cosine: the last learning rate over the first", min=0, max=1)
    warmup: float = setting(0.0, help="linear learning-rate warm-up over this share of the run, on the same clock "
                                      "as the decay (steps, or the time budget with --minutes)", min=0, max=0.5)
    iterations: int = setting(50000, help="training iterations (steps)", min=1)
    minutes: float | None = setting(None, help="time budget: stop (and checkpoint) after M minutes", above=0)
    max_bad_steps: int = setting(20, help="consecutive NaN/inf losses before the run stops", min=1)


@dataclass
class ValidationSettings:
    """Validation on a held-out split or held-out scenes of the training split (never training images)."""

    val_split: str | None = setting(None, help="held-out split for validation")
    val_scenes: list[int] = setting(default_factory=list, help="held-out scenes of the training split")
    val_interval: int = setting(1000, help="validate every K iterations", min=1)
    val_max_instances: int = setting(64, help="validation instances (an evenly spread subset)", min=1)
    val_pnp: bool = setting(True, help="ADD(-S) through the PnP in validation")


@dataclass
class RunSettings:
    """Where and how the run executes, and what it writes."""

    out: str = setting("runs/train", help="run directory (checkpoints, metrics.jsonl, tb/)")
    device: str = setting("auto", help="auto, cpu, cuda or cuda:N")
    amp: bool = setting(True, help="mixed precision: float16 on CUDA, bfloat16 on CPUs with AMX or AVX512-BF16")
    sync_bn: bool = setting(False, help="SyncBatchNorm under DDP")
    seed: int = setting(0, help="random seed")
    threads: str = setting("auto", help="CPU threads: auto (the faster of all cores and one, measured while "
                                        "training) or a fixed count (bit-for-bit repeatable)")
    log_interval: int = setting(10, help="log (metrics.jsonl, and a line with --no-progress) every N steps", min=1)
    checkpoint_interval: int = setting(500, help="write last.pt every N iterations", min=1)
    tensorboard: bool = setting(True, help="TensorBoard event files under OUT/tb")
    progress: bool = setting(True, help="a progress bar (else a log line every --log-interval steps)")


@dataclass
class TrainConfig:
    """Every setting of one training run (one network for one object). Defaults follow the paper."""

    data: DataSettings = field(default_factory=DataSettings)
    network: NetworkSettings = field(default_factory=NetworkSettings)
    loss: LossSettings = field(default_factory=LossSettings)
    optim: OptimSettings = field(default_factory=OptimSettings)
    validation: ValidationSettings = field(default_factory=ValidationSettings)
    run: RunSettings = field(default_factory=RunSettings)

    def __post_init__(self) -> None:
        validate(self)

    def check(self) -> None:
        """Cross-field rules (called by :func:`validate`)."""
        dev = self.run.device
        if dev not in ("auto", "cpu") and not (dev == "cuda" or (dev.startswith("cuda:") and dev[5:].isdigit())):
            raise ConfigError(f"run.device must be auto, cpu, cuda or cuda:N, got {dev!r}")
        lo, hi = self.data.dzi_scale
        if lo > hi:
            raise ConfigError(f"data.dzi_scale must be (low, high) with low <= high, got {self.data.dzi_scale!r}")
        threads = self.run.threads
        if threads != "auto" and not (threads.isdigit() and int(threads) >= 1):
            raise ConfigError(f"run.threads must be 'auto' or a positive integer, got {threads!r}")

    def replace(self, **changes: Any) -> TrainConfig:
        """A validated copy with leaf settings changed by name (``cfg.replace(lr=1e-3, out="x")``)."""
        return from_dict(TrainConfig, merge(to_dict(self), changes), "replace")

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> TrainConfig:
        return from_dict(cls, data, source)


@dataclass
class InferenceSettings:
    """How the Estimator turns network outputs into poses."""

    strategy: str = setting("bfu", help="correspondences: front, back, both, or both + interior (the method)",
                            choices=STRATEGIES)
    iterations: int = setting(150, help="RANSAC hypotheses per object", min=1)
    threshold_px: float = setting(2.0, help="RANSAC inlier threshold in image pixels", above=0)
    threshold_output_px: float = setting(1.5, help="the threshold's floor in network output pixels", above=0)
    refine_error: str = setting("object", help="what the final refinement minimises", choices=REFINE_ERRORS)
    mask_threshold: float = setting(0.5, help="mask probability from which a pixel's correspondences are used",
                                    above=0, max=0.999999)
    seed: int = setting(0, help="RANSAC seed")

    def __post_init__(self) -> None:
        validate(self)


#: Named sets of training settings (``hccepose train --recipe NAME``), applied over the defaults and under a
#: config file and the flags. ``paper``: the defaults (ResNet34 at 256 px, 8 levels, lr 2e-4, ~50k GPU
#: iterations). ``cpu``: what the demo trains on a laptop CPU: the narrow ``lite`` network at 64 px with the 4 code
#: levels that a few thousand steps learn, batch 32, a warmed-up cosine from lr 6e-3, the code loss on the GT
#: mask, the colour chain on half the crops, data loading in the training process, a fixed 4,800 steps (about
#: 13 minutes on two idle cores; README).
RECIPES: dict[str, dict[str, Any]] = {
    "paper": {},
    "cpu": {"preset": "lite", "levels": 4, "batch_size": 32, "lr": 6e-3, "lr_schedule": "cosine", "warmup": 0.02,
            "code_mask": "gt", "augment_p": 0.5, "workers": 0, "cache_images": True, "iterations": 4800,
            "checkpoint_interval": 500},
}


def recipe(name: str) -> dict[str, Any]:
    """The settings of a named recipe (ConfigError listing the known ones)."""
    if name not in RECIPES:
        raise ConfigError(f"--recipe must be one of {sorted(RECIPES)}, got {name!r}")
    return dict(RECIPES[name])


# ------------------------------------------------------------------------------------------ validation


def _is_section(tp: Any) -> bool:
    return dataclasses.is_dataclass(tp) and isinstance(tp, type)


def leaves(cls: type, prefix: str = "") -> list[tuple[str, dataclasses.Field, Any]]:
    """(dotted path, field, type hint) of every leaf setting of a config class, sections expanded."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if _is_section(hints[f.name]):
            out += leaves(hints[f.name], f"{prefix}{f.name}.")
        else:
            out.append((prefix + f.name, f, hints[f.name]))
    return out


def _check_value(path: str, meta: dict, value: Any) -> None:
    if value is None:
        return
    if meta.get("choices") and value not in meta["choices"]:
        raise ConfigError(f"{path} must be one of {meta['choices']}, got {value!r}")
    values = value if isinstance(value, (list, tuple)) else [value]
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        if meta.get("min") is not None and v < meta["min"]:
            raise ConfigError(f"{path} must be >= {meta['min']}, got {value!r}")
        if meta.get("max") is not None and v > meta["max"]:
            raise ConfigError(f"{path} must be <= {meta['max']}, got {value!r}")
        if meta.get("above") is not None and not v > meta["above"]:
            raise ConfigError(f"{path} must be > {meta['above']}, got {value!r}")


def validate(cfg: Any, prefix: str = "") -> None:
    """Check every leaf of ``cfg`` against its field's constraints, then each class's ``check()``; raises
    ConfigError naming the setting."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            validate(value, f"{prefix}{f.name}.")
        else:
            _check_value(prefix + f.name, dict(f.metadata), value)
    if hasattr(cfg, "check"):
        cfg.check()


# ------------------------------------------------------------------------------------------ (de)serialise


def to_dict(cfg: Any) -> dict[str, Any]:
    """A (nested) dataclass as a plain dict of JSON types."""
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
        if isinstance(value, bool) or not isinstance(value, (str, int)):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return str(value)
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


#: keys of the flat format (before the sections) whose leaf has another name now
_RENAMED = {"network": "overrides"}


def _legacy(data: dict[str, Any]) -> dict[str, Any]:
    """Settings of the flat format that changed meaning: ``warmup_steps`` became ``warmup``, the share of the
    run (one clock for warm-up and decay)."""
    data = dict(data)
    if "warmup_steps" in data:
        steps = data.pop("warmup_steps")
        iterations = data.get("iterations", OptimSettings().iterations)
        if isinstance(steps, (int, float)) and isinstance(iterations, int) and iterations > 0:
            data["warmup"] = min(0.5, float(steps) / iterations)
    return data


def nest(cls: type, data: dict[str, Any], source: str = "config") -> dict[str, Any]:
    """A mapping in the sectioned form: section keys stay, every other key moves to the section whose leaf has
    that name (the flat format of older configs and checkpoints). Unknown keys raise ConfigError."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of settings, got {type(data).__name__}")
    data = _legacy(data)
    hints = typing.get_type_hints(cls)
    sections = {name for name, hint in hints.items() if _is_section(hint)}
    owner = {path.split(".")[-1]: path.split(".")[0] for path, _, _ in leaves(cls) if "." in path}
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key in sections and isinstance(value, dict) and _looks_sectioned(hints[key], value):
            out.setdefault(key, {}).update(value)
        elif _RENAMED.get(key) in owner or key in owner:
            leaf = _RENAMED.get(key, key) if key not in owner else key
            out.setdefault(owner[leaf], {})[leaf] = value
        elif key in hints:
            out[key] = value
        else:
            known = sorted(set(owner) | set(hints))
            raise ConfigError(f"{source}: unknown setting {key!r} for {cls.__name__}; known: {known}")
    return out


def _looks_sectioned(section: type, value: dict) -> bool:
    """A section's mapping (its keys are the section's fields), not a flat key that shares the section's name."""
    names = {f.name for f in dataclasses.fields(section)}
    return set(value) <= names


def merge(data: dict[str, Any], changes: dict[str, Any]) -> dict[str, Any]:
    """``data`` (sectioned) with leaf ``changes`` given by leaf name or by section mapping."""
    out = json.loads(json.dumps(data))
    for key, value in changes.items():
        if isinstance(value, dict) and key in out and isinstance(out[key], dict) and \
                set(value) <= set(out[key]):
            out[key].update(value)
            continue
        for section in out.values():
            if isinstance(section, dict) and key in section:
                section[key] = value
                break
        else:
            out[key] = value
    return out


def from_dict(cls: type, data: dict[str, Any], source: str = "config") -> Any:
    """Build config class ``cls`` from a mapping (sectioned or flat); unknown keys and wrong types raise
    ConfigError naming them."""
    hints = typing.get_type_hints(cls)
    if any(_is_section(h) for h in hints.values()):
        data = nest(cls, data, source)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{source}: unknown setting(s) {unknown} for {cls.__name__}; known: {sorted(names)}")
    kwargs = {}
    for k, v in data.items():
        if _is_section(hints[k]):
            kwargs[k] = _build_section(hints[k], v, f"{source}: {k}")
        else:
            kwargs[k] = _coerce(v, hints[k], f"{source}: {k}")
    try:
        return cls(**kwargs)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from e


def _build_section(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(data) - set(hints))
    if unknown:
        raise ConfigError(f"{where}: unknown setting(s) {unknown}; known: {sorted(hints)}")
    return cls(**{k: _coerce(v, hints[k], f"{where}.{k}") for k, v in data.items()})


# ------------------------------------------------------------------------------------------ files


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


def _dump_toml(data: dict[str, Any], prefix: str = "") -> str:
    """TOML for a mapping of values and (nested) tables (None values are left out: TOML has no null)."""
    lines, tables = [], []
    for k, v in data.items():
        if v is None:
            continue
        if isinstance(v, dict):
            tables.append((f"{prefix}{k}", v))
        else:
            lines.append(f"{k} = {_toml_value(v, prefix + k)}")
    text = "\n".join(lines) + ("\n" if lines else "")
    for name, table in tables:
        text += f"\n[{name}]\n" + _dump_toml(table, f"{name}.")
    return text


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
    """Load a config from YAML, TOML or JSON (chosen by the suffix)."""
    return from_dict(cls, read_mapping(path), source=str(path))


def dump_config(cfg: Any, suffix: str) -> str:
    """The text of a config file in the format of ``suffix`` (.yaml, .toml or .json)."""
    data = to_dict(cfg)
    suffix = suffix.lower()
    if suffix in (".yaml", ".yml"):
        return yaml.safe_dump(data, sort_keys=False)
    if suffix == ".toml":
        return _dump_toml(data)
    if suffix == ".json":
        return json.dumps(data, indent=2) + "\n"
    raise ConfigError(f"config file: unknown format {suffix!r} (use .yaml, .toml or .json)")


# ------------------------------------------------------------------------------------------ command line


def flag_name(path: str) -> str:
    """The command-line flag of a leaf setting: its leaf name with dashes (``optim.batch_size`` -> ``--batch-size``)."""
    return "--" + path.split(".")[-1].replace("_", "-")


def add_arguments(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = ()) -> list[str]:
    """Add a flag for every leaf setting of ``cls`` (except ``skip`` and ``flag=False`` ones), grouped by section,
    each defaulting to None so that only the flags given override a config file. Returns the leaf paths."""
    added = []
    groups: dict[str, argparse._ArgumentGroup] = {}
    for path, f, hint in leaves(cls):
        meta = dict(f.metadata)
        leaf = path.split(".")[-1]
        if not meta.get("flag", True) or leaf in skip:
            continue
        section = path.split(".")[0] if "." in path else ""
        group = groups.setdefault(section, parser.add_argument_group(f"{section} settings") if section else parser)
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        kwargs: dict[str, Any] = {"dest": leaf, "default": None, "help": f"{meta.get('help', '')} [{default}]"}
        base = _base_type(hint)
        origin = typing.get_origin(base)
        if base is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif origin in (list, tuple):
            item = typing.get_args(base)[0]
            kwargs.update(type=item, nargs=len(typing.get_args(base)) if origin is tuple else "+")
        else:
            kwargs["type"] = base
        if meta.get("choices"):
            kwargs["choices"] = meta["choices"]
        group.add_argument(flag_name(path), **kwargs)
        added.append(path)
    return added


def _base_type(hint: Any) -> Any:
    """``X | None`` -> X."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0]
    return hint


def values_from_args(args: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The leaf settings given on the command line (flags left at None are not), by leaf name."""
    out = {}
    for path, _, _ in leaves(cls):
        leaf = path.split(".")[-1]
        value = getattr(args, leaf, None)
        if value is not None:
            out[leaf] = list(value) if isinstance(value, tuple) else value
    return out


def save_config(cfg: Any, path: str | Path) -> Path:
    """Write a config as YAML, TOML or JSON (chosen by the suffix), atomically; returns the path."""
    from hccepose.core.io import atomic_write_text

    path = Path(path)
    return atomic_write_text(path, dump_config(cfg, path.suffix))
