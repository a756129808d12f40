"""The settings of training, beside the code that reads them: :class:`TrainConfig` (one network for one object)
in sections (data, network, loss, optim, validation, run), the named recipes (:data:`RECIPES`, :func:`recipe`,
:func:`compose`), and :class:`DetectorTrainConfig` (the 2D detector's run).

The records are frozen; change one with ``cfg.replace(lr=1e-3)`` (TrainConfig, leaf names) or
:func:`dataclasses.replace`. Each leaf carries its help text and limits (:func:`hccepose.config.setting`), the
choices come from the modules that own them (model presets and loss names from :mod:`hccepose.model.names`,
codec schemes from :mod:`hccepose.core.codec`, learning-rate schedules from :mod:`hccepose.train.schedule`,
detector presets from :mod:`hccepose.detect.names`), and ``__post_init__`` adds the rules between fields.
Leaf names are unique across TrainConfig's sections, so the flat format of configs and checkpoints written
before the sections existed still loads. This module does not import torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hccepose.config import ConfigError, from_dict, merge, nest, read_mapping, setting, to_dict, validate
from hccepose.core.codec import SCHEMES
from hccepose.detect.names import PRESET_NAMES as DETECTOR_PRESETS
from hccepose.model.names import CODE_MASKS, PRESET_NAMES, WEIGHTINGS
from hccepose.train.schedule import LR_SCHEDULES

# ------------------------------------------------------------------------------------------------ sections


@dataclass(frozen=True)
class DataSettings:
    """What to train on and how crops are made from it."""

    dataset: str = setting("", help="BOP dataset root (with models/ and the split folders)")
    obj_id: int = setting(1, help="object to train on", min=0)
    split: str = setting("train_pbr", help="training split")
    scenes: list[int] | None = setting(None, help="training scene ids (default: all but the validation scenes)")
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


@dataclass(frozen=True)
class NetworkSettings:
    """The network: a preset, with optional overrides (None keeps the preset's value)."""

    preset: str = setting("resnet34", help="network preset (small and lite are for CPUs)", choices=PRESET_NAMES)
    input_size: int | None = setting(None, help="crop size fed to the network (output = half)", min=8)
    output_size: int | None = setting(None, help="output size (default: half the input)", min=4)
    levels: int | None = setting(None, help="code levels per coordinate (the preset's: 8)", min=1, max=16)
    scheme: str | None = setting(None, help="coordinate code (the preset's: hcce)", choices=SCHEMES)
    pretrained: str | None = setting(None, help="local ImageNet weights for the trunk (nothing downloads)")
    channels_last: bool = setting(True, help="NHWC memory format for the network's activations")
    overrides: dict[str, Any] = setting(default_factory=dict, flag=False,
                                        help="any other NetworkConfig field (backbone, widths, aspp_channels, ...)")


@dataclass(frozen=True)
class LossSettings:
    """The hierarchical loss (paper Sec. 3.3; defaults from the authors' code)."""

    gamma: float = setting(3.0, help="histogram weighting: exponent", min=0)
    sigma: float = setting(3.0, help="histogram weighting: smoothing", min=0)
    window: int = setting(100, help="histogram weighting: steps in the error histogram", min=1)
    weighting: str = setting("h3", help="per-level loss weights from the error histograms", choices=WEIGHTINGS)
    code_mask: str = setting("predicted", help="pixels of the code loss: the predicted mask (authors' code) or "
                                               "the GT mask", choices=CODE_MASKS)


@dataclass(frozen=True)
class OptimSettings:
    """Optimisation and the length of the run (the fields :class:`hccepose.train.schedule.Schedule` reads)."""

    batch_size: int = setting(24, help="batch size per process", min=1)
    lr: float = setting(2e-4, help="Adam learning rate", above=0)
    lr_schedule: str = setting("constant", help="constant, or cosine decay to lr_final_factor * lr at the end",
                               choices=LR_SCHEDULES)
    lr_final_factor: float = setting(0.01, help="cosine: the last learning rate over the first", min=0, max=1)
    warmup: float = setting(0.0, help="linear learning-rate warm-up over this share of the run, on the same clock "
                                      "as the decay (steps, or the time budget when minutes is set)", min=0, max=0.5)
    iterations: int = setting(50000, help="training iterations (steps)", min=1)
    minutes: float | None = setting(None, help="time budget: stop (and checkpoint) after M minutes", above=0)
    max_bad_steps: int = setting(20, help="consecutive NaN/inf losses before the run stops", min=1)


@dataclass(frozen=True)
class ValidationSettings:
    """Validation on a held-out split or held-out scenes of the training split (never training images)."""

    val_split: str | None = setting(None, help="held-out split for validation")
    val_scenes: list[int] = setting(default_factory=list, help="held-out scenes of the training split")
    val_interval: int = setting(1000, help="validate every K iterations", min=1)
    val_max_instances: int = setting(64, help="validation instances (an evenly spread subset)", min=1)
    val_pnp: bool = setting(True, help="ADD(-S) through the PnP in validation")


@dataclass(frozen=True)
class RunSettings:
    """Where and how the run executes, and what it writes."""

    out: str = setting("runs/train", help="run directory (checkpoints, metrics.jsonl, tb/)")
    device: str = setting("auto", help="auto, cpu, cuda or cuda:N")
    amp: bool = setting(True, help="mixed precision: float16 on CUDA, bfloat16 on CPUs with AMX or AVX512-BF16")
    sync_bn: bool = setting(False, help="SyncBatchNorm under DDP")
    seed: int = setting(0, help="random seed")
    threads: str = setting("auto", help="CPU threads: auto (the faster of all cores and one, measured while "
                                        "training) or a fixed count (bit-for-bit repeatable)")
    log_interval: int = setting(10, help="log (metrics.jsonl, and a line when there is no progress bar) every N "
                                         "steps", min=1)
    checkpoint_interval: int = setting(500, help="write last.pt every N iterations", min=1)
    tensorboard: bool = setting(True, help="TensorBoard event files under OUT/tb")
    progress: bool = setting(True, help="a progress bar (else a log line every log_interval steps)")


def _is_device(name: str) -> bool:
    """auto, cpu, cuda or cuda:N (whether this machine has it is checked where the run starts)."""
    return name in ("auto", "cpu", "cuda") or (name.startswith("cuda:") and name[5:].isdigit())


@dataclass(frozen=True)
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
        if not _is_device(self.run.device):
            raise ConfigError(f"must be auto, cpu, cuda or cuda:N, got {self.run.device!r}", field="run.device")
        lo, hi = self.data.dzi_scale
        if lo > hi:
            raise ConfigError(f"must be (low, high) with low <= high, got {self.data.dzi_scale!r}",
                              field="data.dzi_scale")
        threads = self.run.threads
        if threads != "auto" and not (threads.isdigit() and int(threads) >= 1):
            raise ConfigError(f"must be 'auto' or a positive integer, got {threads!r}", field="run.threads")

    def replace(self, **changes: Any) -> TrainConfig:
        """A validated copy with leaf settings changed by name (``cfg.replace(lr=1e-3, out="x")``)."""
        return from_dict(TrainConfig, merge(to_dict(self), changes), "replace")

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> TrainConfig:
        return from_dict(cls, data, source)

    @classmethod
    def upgrade(cls, data: dict[str, Any]) -> dict[str, Any]:
        """Settings of the flat format that changed meaning: ``warmup_steps`` became ``warmup``, the share of the
        run (one clock for warm-up and decay)."""
        data = dict(data)
        if "warmup_steps" in data:
            steps = data.pop("warmup_steps")
            iterations = data.get("iterations", OptimSettings().iterations)
            if isinstance(steps, (int, float)) and isinstance(iterations, int) and iterations > 0:
                data["warmup"] = min(0.5, float(steps) / iterations)
        return data


# ------------------------------------------------------------------------------------------------ recipes

#: Named sets of training settings (``hccepose train --recipe NAME``), applied over the defaults and under a
#: config file and the flags. ``paper``: the defaults (ResNet34 at 256 px, 8 levels, lr 2e-4, ~50k GPU
#: iterations). ``cpu``: what the demo trains on a laptop CPU: the narrow ``lite`` network at 64 px with the 4 code
#: levels that a few thousand steps learn, batch 32, a warmed-up cosine from lr 6e-3, the code loss on the GT
#: mask, the colour chain on half the crops, one data-loading worker beside the training process (with
#: ``threads`` auto the training then takes the other cores: on a busy machine this holds up far better than
#: loading in the training process, benchmarks/train_under_load.py), a fixed 4,800 steps (docs/benchmarks.md:
#: how long they take).
RECIPES: dict[str, dict[str, Any]] = {
    "paper": {},
    "cpu": {"preset": "lite", "levels": 4, "batch_size": 32, "lr": 6e-3, "lr_schedule": "cosine", "warmup": 0.02,
            "code_mask": "gt", "augment_p": 0.5, "workers": 1, "cache_images": True, "iterations": 4800,
            "checkpoint_interval": 500},
}


def recipe(name: str) -> dict[str, Any]:
    """The settings of a named recipe (ConfigError, field ``recipe``, listing the known ones)."""
    if name not in RECIPES:
        raise ConfigError(f"must be one of {sorted(RECIPES)}, got {name!r}", field="recipe")
    return dict(RECIPES[name])


def compose(recipe_name: str | None = None, file: str | Path | None = None, changes: dict[str, Any] | None = None,
            source: str = "settings") -> TrainConfig:
    """A TrainConfig from the defaults, then the recipe ``recipe_name``, then the config ``file`` (YAML, TOML or
    JSON; sectioned or flat), then ``changes`` (leaf settings by name): each later one wins. ConfigError naming
    the source (the file, else ``source``) and the setting that does not fit."""
    data = recipe(recipe_name) if recipe_name else {}
    if file:
        data = merge(nest(TrainConfig, data, "recipe"), nest(TrainConfig, read_mapping(file), str(file)))
    data = merge(nest(TrainConfig, data, "settings"), changes or {})
    return TrainConfig.from_dict(data, source=str(file) if file else source)


# ------------------------------------------------------------------------------------------------ detector

#: default training steps per detector preset: cpu sized to about 6 minutes on 2 idle cores of a bf16 CPU
#: (about 18 on AVX2 only; benchmarks/detector.py measures time and AP); gpu a longer schedule at full resolution
PRESET_ITERATIONS = {"cpu": 1000, "gpu": 10000}


@dataclass(frozen=True)
class DetectorTrainConfig:
    """Every setting of a detector run (``batch_size`` is per process). ``iterations``, ``minutes``,
    ``lr_schedule``, ``warmup`` (share of the run) and ``lr_final_factor`` are the fields of
    :class:`hccepose.train.schedule.Schedule`: the pose trainer's schedule code runs on them. ``iterations``
    None becomes the preset's :data:`PRESET_ITERATIONS`."""

    dataset: str = setting(help="BOP dataset root")
    out: str = setting(help="run folder (detector.pt, metrics.jsonl, tb/)")
    split: str = setting("train_pbr", help="training split")
    obj_ids: tuple[int, ...] | None = setting(None, help="objects (classes) (default: all of the dataset)")
    preset: str = setting("cpu", help="cpu: half resolution, learns within minutes; gpu: full resolution, "
                                      "ResNet34", choices=DETECTOR_PRESETS)
    iterations: int | None = setting(None, help="training steps (default: the preset's: cpu 1000, about 6 min on "
                                                "2 idle cores with bf16, 18 on AVX2 only; gpu 10000)", min=1)
    minutes: float | None = setting(None, help="time budget: stop (and checkpoint) after M minutes", above=0)
    batch_size: int = setting(16, help="batch size per process", min=1)
    lr: float = setting(2e-3, help="Adam learning rate", above=0)
    lr_schedule: str = setting("cosine", help="constant, or cosine decay to lr_final_factor * lr at the end",
                               choices=LR_SCHEDULES)
    warmup: float = setting(0.05, help="linear learning-rate warm-up over this share of the run, in [0, 1)", min=0)
    lr_final_factor: float = setting(0.02, help="cosine: the last learning rate over the first", min=0, max=1)
    box_weight: float = setting(5.0, help="weight of the box loss beside the heatmap loss", min=0)
    scale_range: tuple[float, float] = setting((0.6, 1.5), help="range of the random image scale", above=0)
    min_visib_fract: float = setting(0.1, help="instances visible less than this are not targets (as BOP)",
                                     min=0, max=1)
    cache_images: bool = setting(True, help="keep the decoded, resized images in memory")
    amp: bool = setting(True, help="mixed precision (float16 on CUDA, bfloat16 on CPUs with AMX / AVX512-BF16)")
    device: str = setting("auto", help="auto, cpu, cuda or cuda:N")
    workers: int = setting(0, help="data-loading processes", min=0)
    threads: int | None = setting(None, help="CPU threads (default: the governor chooses)", min=1)
    seed: int = setting(0, help="random seed")
    checkpoint_interval: int = setting(200, help="write detector.pt every N steps", min=1)
    log_interval: int = setting(20, help="log (metrics.jsonl) every N steps", min=1)
    pretrained_backbone: str | None = setting(None, help="local torchvision ResNet state_dict for the trunk "
                                                         "(nothing downloads)")
    tensorboard: bool = setting(True, help="TensorBoard event files under OUT/tb")
    progress: bool = setting(True, help="a progress bar")

    def __post_init__(self) -> None:
        validate(self)
        if self.obj_ids is not None:
            object.__setattr__(self, "obj_ids", tuple(int(i) for i in self.obj_ids))
        if self.iterations is None:
            object.__setattr__(self, "iterations", PRESET_ITERATIONS[self.preset])
        if not math.isfinite(self.lr):
            raise ConfigError(f"must be a finite number, got {self.lr}", field="lr")
        if not self.warmup < 1.0:
            raise ConfigError(f"must be a share of the run in [0, 1), got {self.warmup}", field="warmup")
        lo, hi = self.scale_range
        if lo > hi:
            raise ConfigError(f"must be (low, high) with low <= high, got {self.scale_range}", field="scale_range")

    def replace(self, **changes: Any) -> DetectorTrainConfig:
        """A validated copy with some settings changed."""
        return from_dict(DetectorTrainConfig, {**self.to_dict(), **changes}, "replace")

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> DetectorTrainConfig:
        return from_dict(cls, data, source)


__all__ = ["PRESET_ITERATIONS", "RECIPES", "DataSettings", "DetectorTrainConfig", "LossSettings",
           "NetworkSettings", "OptimSettings", "RunSettings", "TrainConfig", "ValidationSettings", "compose",
           "recipe"]
