"""The 2D detector network: a torchvision ResNet trunk, a small top-down neck to 1/4 resolution, and two heads
(CenterNet / TTFNet style): a per-class centre heatmap and, at every cell, the distances from the cell centre to
the box's four sides (left, top, right, bottom), trained with a GIoU loss (:mod:`hccepose.detect.targets`).

Why this and not torchvision's FCOS / Faster R-CNN: trained from random weights for a few CPU minutes on one
object's PBR images, the heatmap head learns fastest (benchmarks/detector.py and the report of issue 14 give the
figures); the trunk is torchvision's (``weights=None``: nothing downloads).

Coordinates are pixel *edges*: pixel i spans [i, i + 1], so a BOP box [x, y, w, h] is the interval
[x, x + w] x [y, y + h] and scaling an image by s scales every box coordinate by s exactly. Cell j of a
stride-s map has its centre at (j + 1/2) s.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from hccepose.model.torch_files import read_torch_file

log = logging.getLogger(__name__)

#: torchvision ResNets the trunk can be (BasicBlock ones: their stage widths are 64, 128, 256, 512)
BACKBONES = ("resnet18", "resnet34")


@dataclass(frozen=True)
class DetectorConfig:
    """Network and input settings of a detector; saved in its checkpoint.

    ``input_scale``: the factor images are resized by before the network (0.5: a 640x480 image is seen at
    320x240). ``stages``: how many ResNet stages the trunk keeps (3: down to 1/16, 4: to 1/32).
    ``train_crop``: side of the square training crops, in network-input pixels.
    """

    obj_ids: tuple[int, ...]
    preset: str = "cpu"
    backbone: str = "resnet18"
    stages: int = 3
    neck_channels: int = 64
    input_scale: float = 0.5
    train_crop: int = 192
    stride: int = 4
    box_unit: float = 16.0

    def __post_init__(self) -> None:
        if not self.obj_ids or len(set(self.obj_ids)) != len(self.obj_ids):
            raise ValueError(f"DetectorConfig.obj_ids must be distinct object ids, got {self.obj_ids}")
        if self.backbone not in BACKBONES:
            raise ValueError(f"DetectorConfig.backbone must be one of {BACKBONES}, got {self.backbone!r}")
        if self.stages not in (3, 4):
            raise ValueError(f"DetectorConfig.stages must be 3 or 4, got {self.stages}")
        if not 0.05 <= self.input_scale <= 4.0:
            raise ValueError(f"DetectorConfig.input_scale must be in [0.05, 4], got {self.input_scale}")

    @property
    def num_classes(self) -> int:
        return len(self.obj_ids)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["obj_ids"] = [int(i) for i in self.obj_ids]
        return d

    @classmethod
    def from_dict(cls, raw: dict) -> DetectorConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(raw) - names
        if unknown:
            raise ValueError(f"detector config has unknown keys {sorted(unknown)}")
        kwargs = dict(raw)
        kwargs["obj_ids"] = tuple(int(i) for i in raw["obj_ids"])
        return cls(**kwargs)


#: the two presets: ``cpu`` learns within minutes (half resolution, 3 stages); ``gpu`` full resolution, 4 stages
PRESETS: dict[str, dict] = {
    "cpu": {"backbone": "resnet18", "stages": 3, "neck_channels": 64, "input_scale": 0.5, "train_crop": 192},
    "gpu": {"backbone": "resnet34", "stages": 4, "neck_channels": 128, "input_scale": 1.0, "train_crop": 512},
}


def preset_config(preset: str, obj_ids: tuple[int, ...] | list[int], **overrides: object) -> DetectorConfig:
    """The :data:`PRESETS` entry ``preset`` for these objects, with ``overrides`` applied."""
    if preset not in PRESETS:
        raise ValueError(f"unknown detector preset {preset!r}; choose one of {sorted(PRESETS)}")
    return DetectorConfig(obj_ids=tuple(int(i) for i in obj_ids), preset=preset, **{**PRESETS[preset], **overrides})


def _conv_bn_relu(cin: int, cout: int, k: int = 3) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, padding=k // 2, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


class CentreBoxNet(nn.Module):
    """x [B, 3, H, W] (ImageNet-normalised) -> (heatmap logits [B, K, H/4, W/4], box distances [B, 4, H/4, W/4]
    in input pixels, l/t/r/b from each cell centre, always > 0)."""

    def __init__(self, cfg: DetectorConfig) -> None:
        super().__init__()
        import torchvision  # here, not at import: an exported detector (its config only) runs without it

        self.cfg = cfg
        trunk = getattr(torchvision.models, cfg.backbone)(weights=None)
        self.stem = nn.Sequential(trunk.conv1, trunk.bn1, trunk.relu, trunk.maxpool)
        stages = [trunk.layer1, trunk.layer2, trunk.layer3, trunk.layer4][:cfg.stages]
        self.stages = nn.ModuleList(stages)
        widths = [64, 128, 256, 512][:cfg.stages]
        c = cfg.neck_channels
        self.lateral = nn.ModuleList(nn.Conv2d(w, c, 1) for w in widths)
        self.smooth = _conv_bn_relu(c, c)
        self.heat = nn.Sequential(_conv_bn_relu(c, c), nn.Conv2d(c, cfg.num_classes, 1))
        self.box = nn.Sequential(_conv_bn_relu(c, c), nn.Conv2d(c, 4, 1))
        nn.init.constant_(self.heat[-1].bias, -4.6)  # prior 0.01: the background dominates at the start
        nn.init.zeros_(self.box[-1].bias)

    def trunk_modules(self) -> dict[str, nn.Module]:
        """The torchvision ResNet's own parameter names -> modules (for loading a local state_dict)."""
        names = {"conv1": self.stem[0], "bn1": self.stem[1]}
        names.update({f"layer{i + 1}": s for i, s in enumerate(self.stages)})
        return names

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        feats = []
        y = self.stem(x)
        for stage in self.stages:
            y = stage(y)
            feats.append(y)
        top = self.lateral[-1](feats[-1])
        for lat, f in zip(reversed(self.lateral[:-1]), reversed(feats[:-1])):
            top = F.interpolate(top, size=f.shape[-2:], mode="nearest") + lat(f)
        top = self.smooth(top)
        return self.heat(top), F.softplus(self.box(top)) * self.cfg.box_unit


def build_detector(cfg: DetectorConfig) -> CentreBoxNet:
    """A fresh detector network (random weights)."""
    return CentreBoxNet(cfg)


def load_pretrained_backbone(net: CentreBoxNet, path: str | Path) -> int:
    """Load a local torchvision ResNet state_dict (e.g. ImageNet weights saved with ``torch.save``) into the
    trunk; keys of stages the trunk does not keep (``layer4`` with 3 stages, ``fc``) are ignored. Returns the
    number of tensors loaded; ValueError when none matches or a shape differs."""
    state = read_torch_file(path, "pretrained backbone state_dict")
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ValueError(f"{path}: expected a state_dict (dict of tensors), got {type(state).__name__}")
    loaded = 0
    for prefix, module in net.trunk_modules().items():
        sub = {k[len(prefix) + 1:]: v for k, v in state.items() if k.startswith(prefix + ".")}
        if not sub:
            continue
        try:
            module.load_state_dict(sub, strict=True)
        except RuntimeError as e:
            raise ValueError(f"{path}: '{prefix}' does not fit the {net.cfg.backbone} trunk: {e}") from e
        loaded += len(sub)
    if not loaded:
        raise ValueError(f"{path}: no tensor matches a {net.cfg.backbone} trunk (expected keys conv1.*, bn1.*, "
                         f"layer1.* ...)")
    log.info("loaded %d trunk tensors from %s", loaded, path)
    return loaded
