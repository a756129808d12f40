"""The settings: :class:`TrainConfig` in sections (data, network, loss, optim, validation, run),
:class:`InferenceSettings`, and the named training recipes."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hccepose.config.schema import ConfigError, from_dict, merge, setting, to_dict, validate

#: The choices below restate the names their owners define above this floor (model presets, codec schemes, loss
#: weightings and code masks, PnP strategies and refinements); tests/test_config.py pins them equal.
LR_SCHEDULES = ("constant", "cosine")
PRESETS = ("resnet34", "effnet-b4", "small", "lite")
SCHEMES = ("hcce", "hbce", "cce")
WEIGHTINGS = ("h0", "h1", "h3")
CODE_MASKS = ("predicted", "gt")
STRATEGIES = ("f", "b", "bf", "bfu")
REFINE_ERRORS = ("object", "image")
SCORINGS = ("marginal", "count")
#: pnp.MIN_CONFIDENCE restated (config sits below pnp; tests/test_pnp_settings.py pins them equal).
MIN_CONFIDENCE = 0.005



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


@dataclass
class InferenceSettings:
    """How the Estimator turns network outputs into poses."""

    strategy: str = setting("bfu", help="correspondences: front, back, both, or both + interior (the method)",
                            choices=STRATEGIES)
    iterations: int = setting(150, help="RANSAC hypotheses per object", min=1)
    threshold_px: float = setting(2.0, help="RANSAC inlier threshold in image pixels", above=0)
    threshold_output_px: float = setting(1.5, help="the threshold's floor in network output pixels", above=0)
    refine_error: str = setting("object", help="what the final refinement minimises", choices=REFINE_ERRORS)
    scoring: str = setting("marginal", help="how RANSAC ranks hypotheses: the MSAC score over 0.5-4x the threshold "
                                            "(marginal) or the inlier count at it (count, the first round)",
                           choices=SCORINGS)
    min_confidence: float = setting(MIN_CONFIDENCE, help="poses whose PnP confidence (share of pixels the pose "
                                                         "explains) is below this are failures", min=0, max=1)
    mask_threshold: float = setting(0.5, help="mask probability from which a pixel's correspondences are used",
                                    above=0, max=0.999999)
    seed: int = setting(0, help="RANSAC seed")

    def __post_init__(self) -> None:
        validate(self)


#: Named sets of training settings (``hccepose train --recipe NAME``), applied over the defaults and under a
#: config file and the flags. ``paper``: the defaults (ResNet34 at 256 px, 8 levels, lr 2e-4, ~50k GPU
#: iterations). ``cpu``: what the demo trains on a laptop CPU: the narrow ``lite`` network at 64 px with the 4 code
#: levels that a few thousand steps learn, batch 32, a warmed-up cosine from lr 6e-3, the code loss on the GT
#: mask, the colour chain on half the crops, one data-loading worker beside the training process (with
#: ``--threads auto`` the training then takes the other cores: on a busy machine this holds up far better than
#: loading in the training process, benchmarks/train_under_load.py), a fixed 4,800 steps (README: how long).


RECIPES: dict[str, dict[str, Any]] = {
    "paper": {},
    "cpu": {"preset": "lite", "levels": 4, "batch_size": 32, "lr": 6e-3, "lr_schedule": "cosine", "warmup": 0.02,
            "code_mask": "gt", "augment_p": 0.5, "workers": 1, "cache_images": True, "iterations": 4800,
            "checkpoint_interval": 500},
}


def recipe(name: str) -> dict[str, Any]:
    """The settings of a named recipe (ConfigError listing the known ones)."""
    if name not in RECIPES:
        raise ConfigError(f"--recipe must be one of {sorted(RECIPES)}, got {name!r}")
    return dict(RECIPES[name])
