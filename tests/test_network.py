"""Networks: output shapes, output stride, settings checks, pretrained loading, helpers."""

from __future__ import annotations

import math

import pytest
import torch
import torchvision

from hccepose.model.network import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    PRESETS,
    NetworkConfig,
    build_network,
    normalise_images,
    split_output,
)


@pytest.mark.parametrize("name, trunk_size", [("small", 8), ("resnet34", 32), ("effnet-b4", 32), ("lite", 8)])
def test_output_shape_and_stride(name: str, trunk_size: int) -> None:
    torch.manual_seed(0)
    cfg = PRESETS[name]
    net = build_network(name).eval()
    x = torch.randn(2, 3, cfg.input_size, cfg.input_size)
    trunk_out: list[tuple[torch.Tensor, ...]] = []
    net.trunk.register_forward_hook(lambda module, inputs, output: trunk_out.append(output))
    with torch.no_grad():
        out = net(x)
    s2, s4, s_deep = trunk_out[0]
    assert tuple(out.shape) == (2, 49, cfg.input_size // 2, cfg.input_size // 2)
    assert out.shape[-1] == cfg.output_size
    assert s2.shape[-1] == cfg.input_size // 2 and s4.shape[-1] == cfg.input_size // 4
    assert s_deep.shape[-1] == trunk_size  # 1/8 for the paper's networks, 1/16 for the CPU preset
    assert torch.isfinite(out).all()
    # The two batch items differ, so the output is not a constant.
    assert (out[0] - out[1]).abs().max() > 0


def test_lite_trunk_widths_and_output_strides() -> None:
    for stride, deep in ((8, 12), (16, 6)):
        cfg = PRESETS["lite"].replace(input_size=96, output_size=48, output_stride=stride, widths=(8, 16, 24, 40))
        net = build_network(cfg).eval()
        with torch.no_grad():
            s2, s4, s_deep = net.trunk(torch.randn(1, 3, 96, 96))
        assert (s2.shape[1], s4.shape[1], s_deep.shape[1]) == (8, 16, 40)
        assert (s2.shape[-1], s4.shape[-1], s_deep.shape[-1]) == (48, 24, deep)
    dilations = {m.dilation for m in build_network("lite").trunk.layer4.modules() if isinstance(m, torch.nn.Conv2d)}
    assert dilations == {(1, 1), (2, 2)}  # 3x3 convs of the 1/16 stage dilated 2 at output stride 8
    small = sum(p.numel() for p in build_network("lite").parameters())
    assert small < 0.2 * sum(p.numel() for p in build_network("small").parameters())
    with pytest.raises(ValueError, match="widths"):
        NetworkConfig(backbone="lite", widths=(8, 16, 24))
    with pytest.raises(ValueError, match="1/16 at most"):
        build_network(PRESETS["lite"].replace(output_stride=32))


def test_scheme_and_levels_set_channels() -> None:
    for scheme, levels, channels in (("cce", 8, 7), ("hbce", 4, 25), ("hcce", 3, 19)):
        net = build_network(PRESETS["small"].replace(scheme=scheme, levels=levels)).eval()
        with torch.no_grad():
            out = net(torch.zeros(1, 3, 64, 64))
        assert tuple(out.shape) == (1, channels, 32, 32)
        mask, front, back = split_output(out, (channels - 1) // 2)
        assert mask.shape[1] == 1 and front.shape[1] == back.shape[1] == (channels - 1) // 2
        assert torch.equal(torch.cat([mask, front, back], dim=1), out)


def test_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="output_size must be input_size / 2"):
        NetworkConfig(input_size=256, output_size=256)
    with pytest.raises(ValueError, match="input_size must be a multiple"):
        NetworkConfig(input_size=100, output_size=50)
    with pytest.raises(ValueError, match="backbone"):
        NetworkConfig(backbone="vgg16")
    with pytest.raises(ValueError, match="scheme"):
        NetworkConfig(scheme="gray")
    with pytest.raises(ValueError, match="preset"):
        build_network("resnet99")
    net = build_network("small")
    with pytest.raises(ValueError, match="multiples of 16"):
        net(torch.zeros(1, 3, 72, 72))
    with pytest.raises(ValueError, match=r"\[B, 49, h, w\]"):
        split_output(torch.zeros(1, 48, 4, 4), 24)


def test_pretrained_missing_file_names_path(tmp_path) -> None:
    path = tmp_path / "nope" / "resnet18.pth"
    with pytest.raises(FileNotFoundError, match="nope/resnet18.pth"):
        build_network(PRESETS["small"].replace(pretrained=str(path)))


def test_pretrained_state_dict_loads_into_trunk(tmp_path, caplog) -> None:
    torch.manual_seed(1)
    ref = torchvision.models.resnet18(weights=None)
    with torch.no_grad():
        ref.conv1.weight.fill_(0.125)
        ref.layer4[1].bn2.running_mean.fill_(3.0)
    path = tmp_path / "resnet18_imagenet.pth"
    torch.save(ref.state_dict(), path)
    net = build_network(PRESETS["small"].replace(pretrained=str(path)))
    own = net.trunk.state_dict()
    for key, value in ref.state_dict().items():
        if key.startswith("fc."):
            assert key not in own
        else:
            assert torch.equal(own[key], value), key
    assert torch.all(net.trunk.conv1.weight == 0.125)
    # A file whose keys do not fit the trunk at all is refused, naming the file.
    bad = tmp_path / "other.pth"
    torch.save({"foo.weight": torch.zeros(3)}, bad)
    with pytest.raises(ValueError, match="other.pth"):
        build_network(PRESETS["small"].replace(pretrained=str(bad)))
    # A ResNet34 file into a ResNet18 trunk: shape mismatches are named.
    r34 = tmp_path / "r34.pth"
    torch.save({"layer1.0.conv1.weight": torch.zeros(64, 64, 3, 3), "fc.weight": torch.zeros(1000, 512),
                "conv1.weight": torch.zeros(64, 3, 5, 5)}, r34)
    with pytest.raises(ValueError, match="shape mismatch"):
        build_network(PRESETS["small"].replace(pretrained=str(r34)))


def test_normalise_images() -> None:
    img = torch.zeros(1, 2, 2, 3, dtype=torch.uint8)
    img[0, 0, 0] = torch.tensor([255, 0, 51], dtype=torch.uint8)
    out = normalise_images(img, channels_last=True)
    assert out.shape == (1, 3, 2, 2) and out.dtype == torch.float32
    expect = [(1.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0], -IMAGENET_MEAN[1] / IMAGENET_STD[1],
              (0.2 - IMAGENET_MEAN[2]) / IMAGENET_STD[2]]
    for c in range(3):
        assert math.isclose(float(out[0, c, 0, 0]), expect[c], rel_tol=1e-5)
    assert torch.equal(normalise_images(img.permute(0, 3, 1, 2).contiguous()), out)
    with pytest.raises(TypeError, match="uint8"):
        normalise_images(img.float())
    with pytest.raises(ValueError, match="shape"):
        normalise_images(img)  # channels-last data read as channels-first
