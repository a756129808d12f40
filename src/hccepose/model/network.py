"""The code-prediction networks: a dilated trunk (output stride 8), an ASPP head and a decoder with skips.

Two trunks follow the paper: ResNet34 (its ablation network, after ZebraPose) and EfficientNet-B4 (its
comparison network); a ResNet18 ``small`` preset at 128 -> 64 is for CPU runs and tests. Every variant maps
``x [B, 3, S, S]`` (float, ImageNet-normalised, see :func:`hccepose.core.images.normalise_images`) to raw logits
``[B, 1 + 2C, S/2, S/2]``: channel 0 the mask, then C front-code channels, then C back-code channels, with
``C = codec.code_channels(scheme, levels)`` (:func:`split_output` cuts them apart).

Layout (resolutions relative to the input)::

    trunk: stem -> 1/2 (skip) -> 1/4 (skip) -> ... -> 1/8 (later stride-2 stages turned dilated, stride 1)
    ASPP at 1/8: 1x1, 3x3 at dilations 6/12/18, image pooling -> concat -> 1x1
    (the ``small`` preset stops dilating one stage earlier: features at 1/16, ASPP dilations 2/4/6)
    decoder: up to 1/4, concat skip, 2 x conv3x3 -> up to 1/2, concat skip, 2 x conv3x3 -> 1x1 -> 1 + 2C

Weights start random (``weights=None``: nothing downloads); ``NetworkConfig.pretrained`` names a local
torchvision ImageNet state_dict that is loaded into the trunk (:func:`load_pretrained`).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
import torchvision
from torch import nn

from hccepose.core import codec
from hccepose.core.images import IMAGENET_MEAN, IMAGENET_STD, normalise_images
from hccepose.model.torch_files import read_torch_file

__all__ = ["BACKBONES", "IMAGENET_MEAN", "IMAGENET_STD", "PRESETS", "CodeNetwork", "NetworkConfig", "build_network",
           "load_pretrained", "normalise_images", "split_output"]

log = logging.getLogger(__name__)

BACKBONES = ("resnet34", "effnet-b4", "resnet18", "lite")

@dataclass
class NetworkConfig:
    """Settings of one network; ``output_size`` must be ``input_size / 2``, ``input_size`` a multiple of
    ``output_stride`` (8 as in the paper: the last two stride-2 stages dilated; 16 dilates only the last one,
    32 none -- cheaper, used by the CPU preset)."""

    backbone: str = "resnet34"
    input_size: int = 256
    output_size: int = 128
    levels: int = 8
    scheme: str = "hcce"
    pretrained: str | None = None
    aspp_channels: int = 256
    decoder_channels: int = 128
    output_stride: int = 8
    aspp_dilations: tuple[int, ...] = (6, 12, 18)
    widths: tuple[int, ...] = (32, 64, 128, 128)  # "lite" trunk only: channels at 1/2, 1/4, 1/8, 1/16

    def __post_init__(self) -> None:
        self.aspp_dilations = tuple(int(d) for d in self.aspp_dilations)
        self.widths = tuple(int(w) for w in self.widths)
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the field when a setting is out of range."""
        if self.backbone not in BACKBONES:
            raise ValueError(f"NetworkConfig.backbone must be one of {BACKBONES}, got {self.backbone!r}")
        for name in ("input_size", "output_size", "aspp_channels", "decoder_channels"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"NetworkConfig.{name} must be a positive integer, got {value!r}")
        if self.output_stride not in (8, 16, 32):
            raise ValueError(f"NetworkConfig.output_stride must be 8, 16 or 32, got {self.output_stride!r}")
        if self.input_size % self.output_stride != 0:
            raise ValueError(f"NetworkConfig.input_size must be a multiple of output_stride={self.output_stride}, "
                             f"got {self.input_size}")
        if len(self.widths) != 4 or any(w < 1 for w in self.widths):
            raise ValueError(f"NetworkConfig.widths must be 4 positive channel counts, got {self.widths!r}")
        if not self.aspp_dilations or any(d < 1 for d in self.aspp_dilations):
            raise ValueError(f"NetworkConfig.aspp_dilations must be positive integers, got {self.aspp_dilations!r}")
        if self.output_size * 2 != self.input_size:
            raise ValueError(f"NetworkConfig.output_size must be input_size / 2 = {self.input_size // 2}, "
                             f"got output_size={self.output_size} for input_size={self.input_size}")
        codec.code_channels(self.scheme, self.levels)  # raises ValueError on a bad scheme or levels

    @property
    def code_channels(self) -> int:
        """Channels per surface, C."""
        return codec.code_channels(self.scheme, self.levels)

    @property
    def out_channels(self) -> int:
        """1 + 2C."""
        return 1 + 2 * self.code_channels

    def replace(self, **changes: object) -> NetworkConfig:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


PRESETS: dict[str, NetworkConfig] = {
    "resnet34": NetworkConfig(backbone="resnet34", input_size=256, output_size=128),
    "effnet-b4": NetworkConfig(backbone="effnet-b4", input_size=256, output_size=128),
    # CPU preset: output stride 16 (8x8 features at 128 input) with ASPP dilations scaled to that map.
    "small": NetworkConfig(backbone="resnet18", input_size=128, output_size=64, aspp_channels=64,
                           decoder_channels=32, output_stride=16, aspp_dilations=(2, 4, 6)),
    # laptop-CPU preset (the demo's): a narrow ResNet trunk at 64 -> 32, output stride 8.
    "lite": NetworkConfig(backbone="lite", input_size=64, output_size=32, aspp_channels=64, decoder_channels=32,
                          output_stride=8, aspp_dilations=(2, 4, 6)),
}


def split_output(out: torch.Tensor, channels_per_surface: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """[B, 1 + 2C, h, w] -> (mask logit [B, 1, h, w], front [B, C, h, w], back [B, C, h, w])."""
    c = int(channels_per_surface)
    if out.dim() != 4 or out.shape[1] != 1 + 2 * c:
        raise ValueError(f"network output must have shape [B, {1 + 2 * c}, h, w] for {c} channels per surface, "
                         f"got {tuple(out.shape)}")
    return out[:, :1], out[:, 1:1 + c], out[:, 1 + c:]


# ---------------------------------------------------------------------------------------------- trunks


def _dilate(stage: nn.Module, dilation: int) -> None:
    """Turn a stride-2 stage into a stride-1 one with dilated k x k convolutions (k > 1), in place."""
    for m in stage.modules():
        if isinstance(m, nn.Conv2d):
            if m.stride != (1, 1):
                m.stride = (1, 1)
            k = m.kernel_size[0]
            if k > 1:
                m.dilation = (dilation, dilation)
                m.padding = (dilation * (k - 1) // 2, dilation * (k - 1) // 2)


def _dilate_stages(stages: list[nn.Module], output_stride: int) -> None:
    """Make the last stride-2 stages of an OS-32 trunk stride 1 so it reaches ``output_stride``.

    ``stages`` lists, per original stride-2 stage at 1/16 and at 1/32, the modules from it up to the next
    stride-2 stage; each dilated stage doubles the dilation of everything after it.
    """
    n_dilated = {8: 2, 16: 1, 32: 0}[output_stride]
    dilation = 1
    for i, group in enumerate(stages):
        if i >= len(stages) - n_dilated:
            dilation *= 2
            for m in group:
                _dilate(m, dilation)


class ResNetTrunk(nn.Module):
    """torchvision ResNet (18/34) without the classifier; at output stride 8 layer3/layer4 are dilated 2/4.

    Submodule names match torchvision's, so its ImageNet state_dict loads directly (``fc.*`` is unused).
    BasicBlock refuses ``replace_stride_with_dilation``, so the stages are dilated after construction.
    """

    def __init__(self, depth: int, output_stride: int = 8) -> None:
        super().__init__()
        net = {18: torchvision.models.resnet18, 34: torchvision.models.resnet34}[depth](weights=None)
        _dilate_stages([[net.layer3], [net.layer4]], output_stride)
        self.conv1, self.bn1, self.relu, self.maxpool = net.conv1, net.bn1, net.relu, net.maxpool
        self.layer1, self.layer2, self.layer3, self.layer4 = net.layer1, net.layer2, net.layer3, net.layer4
        self.skip_channels = (64, 64)  # at 1/2 and 1/4
        self.out_channels = 512

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> (features at 1/2, at 1/4, at 1/output_stride)."""
        s2 = self.relu(self.bn1(self.conv1(x)))
        s4 = self.layer1(self.maxpool(s2))
        s8 = self.layer4(self.layer3(self.layer2(s4)))
        return s2, s4, s8


class LiteTrunk(nn.Module):
    """A narrow ResNet for CPU training from random weights: a 3x3 stride-2 stem and one torchvision BasicBlock
    at 1/2, then two BasicBlocks per stage at 1/4, 1/8 and 1/16 with ``widths`` channels; at output stride 8
    the 1/16 stage is made stride 1 and dilated 2 (as ResNetTrunk's layer4)."""

    def __init__(self, widths: tuple[int, ...] = (32, 64, 128, 128), output_stride: int = 8) -> None:
        super().__init__()
        from torchvision.models.resnet import BasicBlock

        def stage(cin: int, cout: int, stride: int, blocks: int) -> nn.Sequential:
            down = None
            if stride != 1 or cin != cout:
                down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
            return nn.Sequential(BasicBlock(cin, cout, stride, down),
                                 *[BasicBlock(cout, cout) for _ in range(blocks - 1)])

        w = widths
        self.stem = _conv_bn_relu(3, w[0], 3)
        self.stem[0].stride = (2, 2)
        self.layer1 = stage(w[0], w[0], 1, 1)
        self.layer2 = stage(w[0], w[1], 2, 2)
        self.layer3 = stage(w[1], w[2], 2, 2)
        self.layer4 = stage(w[2], w[3], 2, 2)
        if output_stride == 32:
            raise ValueError("NetworkConfig.output_stride: the lite trunk reaches 1/16 at most, use 8 or 16")
        _dilate_stages([[self.layer4]], output_stride * 2)  # OS 8: layer4 dilated; OS 16: unchanged
        self.skip_channels = (w[0], w[1])
        self.out_channels = w[3]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> (features at 1/2, at 1/4, at 1/output_stride)."""
        s2 = self.layer1(self.stem(x))
        s4 = self.layer2(s2)
        return s2, s4, self.layer4(self.layer3(s4))


class EfficientNetTrunk(nn.Module):
    """torchvision EfficientNet-B4 ``features``; at output stride 8 stages 4 and 6 (the last stride-2 ones)
    are made stride 1, dilated 2 and 4 from there on. ``features.*`` keys match torchvision's state_dict."""

    def __init__(self, output_stride: int = 8) -> None:
        super().__init__()
        net = torchvision.models.efficientnet_b4(weights=None)
        self.features = net.features
        f = self.features
        _dilate_stages([[f[4], f[5]], [f[6], f[7], f[8]]], output_stride)
        self.skip_channels = (self._channels(1), self._channels(2))  # at 1/2 and 1/4
        self.out_channels = self._channels(8)

    def _channels(self, idx: int) -> int:
        convs = [m for m in self.features[idx].modules() if isinstance(m, nn.Conv2d)]
        return convs[-1].out_channels

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> (features at 1/2, at 1/4, at 1/output_stride)."""
        f = self.features
        s2 = f[1](f[0](x))
        s4 = f[2](s2)
        s8 = s4
        for stage in f[3:]:
            s8 = stage(s8)
        return s2, s4, s8


# ---------------------------------------------------------------------------------------------- head


def _conv_bn_relu(cin: int, cout: int, k: int = 3, dilation: int = 1) -> nn.Sequential:
    pad = dilation * (k - 1) // 2
    return nn.Sequential(nn.Conv2d(cin, cout, k, padding=pad, dilation=dilation, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling: 1x1, three 3x3 at the given dilations, image pooling; fused by a 1x1."""

    def __init__(self, cin: int, cout: int, dilations: tuple[int, ...] = (6, 12, 18)) -> None:
        super().__init__()
        self.branches = nn.ModuleList([_conv_bn_relu(cin, cout, 1)] +
                                      [_conv_bn_relu(cin, cout, 3, d) for d in dilations])
        # Image pooling without BatchNorm: at batch 1 the pooled map is a single value per channel.
        self.pool = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(cin, cout, 1), nn.ReLU(inplace=True))
        self.project = _conv_bn_relu(cout * (len(dilations) + 2), cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        outs = [b(x) for b in self.branches]
        outs.append(self.pool(x).expand(-1, -1, x.shape[2], x.shape[3]))
        return self.project(torch.cat(outs, dim=1))


class CodeNetwork(nn.Module):
    """Trunk -> ASPP -> decoder with 1/4 and 1/2 skips -> 1x1 to ``cfg.out_channels`` logits at half resolution."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.trunk: ResNetTrunk | EfficientNetTrunk | LiteTrunk
        if cfg.backbone == "effnet-b4":
            self.trunk = EfficientNetTrunk(cfg.output_stride)
        elif cfg.backbone == "lite":
            self.trunk = LiteTrunk(cfg.widths, cfg.output_stride)
        else:
            self.trunk = ResNetTrunk(18 if cfg.backbone == "resnet18" else 34, cfg.output_stride)
        a, d = cfg.aspp_channels, cfg.decoder_channels
        skip2, skip4 = self.trunk.skip_channels
        self.aspp = ASPP(self.trunk.out_channels, a, cfg.aspp_dilations)
        self.up4 = nn.Sequential(_conv_bn_relu(a + skip4, d), _conv_bn_relu(d, d))
        self.up2 = nn.Sequential(_conv_bn_relu(d + skip2, d), _conv_bn_relu(d, d))
        self.head = nn.Conv2d(d, cfg.out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, 3, S, S] (S a multiple of the output stride) -> logits [B, 1 + 2C, S/2, S/2]."""
        return self.head(self.features(x))

    def features(self, x: torch.Tensor, film: Sequence[tuple[torch.Tensor, torch.Tensor]] | None = None
                 ) -> torch.Tensor:
        """x [B, 3, S, S] -> the decoder's features [B, decoder_channels, S/2, S/2] (what the 1x1 head reads).

        ``film``: three per-sample (scale, shift) pairs [B, c] applied as ``y * scale + shift`` after the ASPP
        (c = aspp_channels) and after each decoder stage (c = decoder_channels): how
        :class:`hccepose.model.shared.SharedCodeNetwork` conditions the decoder on the object."""
        os_ = self.cfg.output_stride
        if x.dim() != 4 or x.shape[1] != 3 or x.shape[2] % os_ or x.shape[3] % os_:
            raise ValueError(f"network input must be [B, 3, H, W] with H, W multiples of {os_}, "
                             f"got {tuple(x.shape)}")
        s2, s4, s8 = self.trunk(x)
        y = _modulate(self.aspp(s8), film, 0)
        y = F.interpolate(y, size=s4.shape[2:], mode="bilinear", align_corners=False)
        y = _modulate(self.up4(torch.cat([y, s4], dim=1)), film, 1)
        y = F.interpolate(y, size=s2.shape[2:], mode="bilinear", align_corners=False)
        return _modulate(self.up2(torch.cat([y, s2], dim=1)), film, 2)


def _modulate(y: torch.Tensor, film: Sequence[tuple[torch.Tensor, torch.Tensor]] | None, k: int) -> torch.Tensor:
    """``y * scale + shift`` with the k-th (scale, shift) pair of ``film`` ([B, c] each), or y without one."""
    if film is None:
        return y
    scale, shift = film[k]
    return y * scale[:, :, None, None] + shift[:, :, None, None]


def load_pretrained(trunk: nn.Module, path: str | Path) -> tuple[list[str], list[str]]:
    """Load a local torchvision ImageNet state_dict (or a dict holding one under "state_dict"/"model") into a
    trunk, non-strictly. Returns (missing keys, unexpected keys); logs them. Raises FileNotFoundError naming
    the path, ValueError naming it when the file cannot be read, no key of it matches the trunk or shapes
    disagree."""
    path = Path(path)
    state = read_torch_file(path, "pretrained weights file")
    if isinstance(state, dict):
        for key in ("state_dict", "model"):
            if isinstance(state.get(key), dict):
                state = state[key]
                break
    if not isinstance(state, dict):
        raise ValueError(f"pretrained weights file {path} does not hold a state_dict (got {type(state).__name__})")
    own = trunk.state_dict()
    if not any(k in own for k in state):
        raise ValueError(f"pretrained weights file {path}: none of its {len(state)} keys match the trunk "
                         f"(e.g. {next(iter(state), None)!r} vs {next(iter(own), None)!r})")
    bad = [k for k, v in state.items() if k in own and tuple(v.shape) != tuple(own[k].shape)]
    if bad:
        raise ValueError(f"pretrained weights file {path}: shape mismatch for {bad[:5]} (wrong backbone?)")
    result = trunk.load_state_dict(state, strict=False)
    missing, unexpected = list(result.missing_keys), list(result.unexpected_keys)
    if missing:
        log.warning("pretrained %s: %d trunk keys missing (kept random), e.g. %s", path, len(missing), missing[:5])
    if unexpected:
        log.info("pretrained %s: %d keys unused (e.g. classifier), e.g. %s", path, len(unexpected), unexpected[:5])
    return missing, unexpected


def build_network(cfg: NetworkConfig | str = "resnet34") -> CodeNetwork:
    """A network for ``cfg`` (a NetworkConfig or a PRESETS name); loads ``cfg.pretrained`` into the trunk."""
    if isinstance(cfg, str):
        if cfg not in PRESETS:
            raise ValueError(f"unknown network preset {cfg!r}; expected one of {sorted(PRESETS)}")
        cfg = dataclasses.replace(PRESETS[cfg])  # a copy: the network's cfg never aliases the preset
    net = CodeNetwork(cfg)
    if cfg.pretrained is not None:
        load_pretrained(net.trunk, cfg.pretrained)
    return net
