"""The typed checkpoint: a file written before the record existed (format version 1) still loads with the same
network output; save / load round trip; every broken file is a ValueError naming it; ModelInfo's one
(de)serialiser is the models_info.json entry."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from hccepose.bop import load_models_info, save_models_info
from hccepose.core.model_info import ContinuousSymmetry, ModelInfo
from hccepose.inference import Estimator
from hccepose.model import (
    Checkpoint,
    NetworkConfig,
    ResumeState,
    build_model,
    build_network,
    load_checkpoint,
    load_network,
    save_checkpoint,
)

V1 = Path(__file__).parent / "data" / "checkpoint_v1_lite.pt"
# What the code at f0b06bf (before the typed record) gave for this file: train.load_checkpoint(V1) and the
# network's output on torch.randn(1, 3, 32, 32, generator=torch.Generator().manual_seed(0)), in float64 sums.
V1_OUTPUT_SUM = 189.66809864807874
V1_OUTPUT_ABS_SUM = 2063.1492320457473
V1_OUTPUT_FIRST = [-0.11005572229623795, -0.11468662321567535, -0.10528729110956192, -0.10134454816579819]
RZ = np.diag([-1.0, -1.0, 1.0, 1.0])  # 180 degrees about z: the symmetry the old run's models_info named


def _fixed_input() -> torch.Tensor:
    return torch.randn(1, 3, 32, 32, generator=torch.Generator().manual_seed(0))


def _info() -> ModelInfo:
    return ModelInfo(diameter=81.5, min_xyz=[-30.0, -20.0, -15.5], size_xyz=[60.0, 40.0, 31.0],
                     symmetries_discrete=[RZ],
                     symmetries_continuous=[ContinuousSymmetry(axis=[0.0, 0.0, 1.0], offset=[0.0, 1.0, 0.0])])


def _tiny_checkpoint(resume: bool = True) -> Checkpoint:
    net = NetworkConfig(backbone="lite", input_size=32, output_size=16, aspp_channels=8, decoder_channels=8,
                        aspp_dilations=(2, 4, 6), widths=(4, 4, 8, 8))
    torch.manual_seed(0)
    model = build_network(net)
    state = ResumeState(optimizer={"state": {}, "param_groups": []}, scaler={}, loss={"h": torch.arange(3.0)},
                        rng=[{"torch": torch.get_rng_state(), "python": (3, (1, 2), None)}], nan_streak=2,
                        world_size=1) if resume else None
    return Checkpoint(network=net, obj_id=7, info=_info(), weights=model.state_dict(), crop_scale=1.25,
                      decode_levels=5, config={"obj_id": 7, "lr": 1e-3}, step=11, best_score=0.5,
                      best_key=[0.5, 0.25, -1.0], val={"score": 0.5}, resume=state)


def test_a_version_1_checkpoint_still_loads_with_the_same_output():
    ckpt = load_checkpoint(V1)
    assert ckpt.version == 1 and ckpt.source == str(V1)
    assert ckpt.obj_id == 1 and ckpt.scheme == "hcce" and ckpt.levels == 8 and ckpt.decode_levels == 4
    assert (ckpt.input_size, ckpt.output_size, ckpt.crop_scale, ckpt.step) == (32, 16, 1.5, 2)
    assert ckpt.network.backbone == "lite" and ckpt.network.widths == (4, 4, 8, 8)
    assert (ckpt.network.aspp_channels, ckpt.network.decoder_channels) == (8, 8)
    assert ckpt.info == ModelInfo(diameter=78.10249675906654, min_xyz=[-30.0, -20.0, -15.0],
                                  size_xyz=[60.0, 40.0, 30.0], symmetries_discrete=[RZ])
    assert ckpt.best_score == 0.0 and ckpt.best_key[:2] == [0.0, 0.0] and ckpt.val["instances"] == 2.0
    assert ckpt.config["preset"] == "lite" and ckpt.config["seed"] == 5
    r = ckpt.resume
    assert r is not None and r.world_size == 1 and r.nan_streak == 0 and len(r.rng) == 1
    assert set(r.rng[0]) == {"torch", "python"} and len(r.optimizer["state"]) > 0
    assert set(r.loss) == {"history", "history_count"} and int(r.loss["history_count"]) == 2  # 2 steps seen
    model = build_model(ckpt)
    assert not model.training
    with torch.no_grad():
        out = model(_fixed_input()).double()
    assert out.shape == (1, 49, 16, 16)
    assert float(out.sum()) == pytest.approx(V1_OUTPUT_SUM, rel=1e-6)
    assert float(out.abs().sum()) == pytest.approx(V1_OUTPUT_ABS_SUM, rel=1e-6)
    assert out.flatten()[:4].tolist() == pytest.approx(V1_OUTPUT_FIRST, rel=1e-5)


def test_a_version_1_checkpoint_resaves_as_the_current_version(tmp_path):
    old = load_checkpoint(V1)
    path = save_checkpoint(old, tmp_path / "v2.pt")
    new = load_checkpoint(path)
    assert new.version == 2 and new.info == old.info and new.decode_levels == old.decode_levels
    assert torch.load(path, weights_only=True)["model_info"] == old.info.to_dict()
    with torch.no_grad():
        assert torch.equal(build_model(new)(_fixed_input()), build_model(old)(_fixed_input()))


def test_save_load_round_trip(tmp_path):
    ckpt = _tiny_checkpoint()
    path = save_checkpoint(ckpt, tmp_path / "run" / "last.pt")
    assert [p.name for p in path.parent.iterdir()] == ["last.pt"]  # atomic: no temporary file left
    back = load_checkpoint(path)
    for name in ("network", "obj_id", "info", "crop_scale", "decode_levels", "config", "step", "best_score",
                 "best_key", "val"):
        assert getattr(back, name) == getattr(ckpt, name), name
    assert back.weights.keys() == ckpt.weights.keys()
    assert all(torch.equal(back.weights[k], ckpt.weights[k]) for k in ckpt.weights)
    assert back.resume.nan_streak == 2 and torch.equal(back.resume.loss["h"], torch.arange(3.0))
    assert torch.equal(back.resume.rng[0]["torch"], ckpt.resume.rng[0]["torch"])
    model, again = load_network(path)
    assert isinstance(model, torch.nn.Module) and again.obj_id == 7
    # inference reads the same record: an Estimator from the file carries its decode settings
    net = Estimator.from_checkpoints([path]).networks[7]
    assert (net.info, net.crop_scale, net.decode_levels, net.input_size) == (ckpt.info, 1.25, 5, 32)


def test_a_checkpoint_without_resume_state_has_none(tmp_path):
    path = save_checkpoint(_tiny_checkpoint(resume=False), tmp_path / "best.pt")
    assert "optimizer" not in torch.load(path, weights_only=True)
    assert load_checkpoint(path).resume is None


def _broken_files(tmp_path: Path) -> dict[str, Path]:
    good = save_checkpoint(_tiny_checkpoint(), tmp_path / "good.pt")
    raw = torch.load(good, weights_only=True)
    files = {"garbage": b"\x00\x01not a torch file at all" * 10, "empty": b"",
             "truncated": good.read_bytes()[: good.stat().st_size // 2]}
    out = {}
    for name, data in files.items():
        out[name] = tmp_path / f"{name}.pt"
        out[name].write_bytes(data)
    with zipfile.ZipFile(tmp_path / "zip.pt", "w") as z:  # a zip, but not torch's layout
        z.writestr("archive/other.txt", "hello")
    out["zip"] = tmp_path / "zip.pt"
    for name, obj in {"a_list": [1, 2, 3], "untagged": {"model": {}},
                      "no_weights": {k: v for k, v in raw.items() if k != "model"},
                      "no_info_field": {**raw, "model_info": {"diameter": 1.0}},
                      "bad_network": {**raw, "network": {**raw["network"], "backbone": "vgg"}},
                      "unknown_network_field": {**raw, "network": {**raw["network"], "depth": 3}},
                      "future_version": {**raw, "version": 99}}.items():
        out[name] = tmp_path / f"{name}.pt"
        torch.save(obj, out[name])
    return out


def test_broken_checkpoints_raise_value_error_naming_the_file(tmp_path):
    for path in _broken_files(tmp_path).values():
        with pytest.raises(ValueError, match=str(path)):
            load_checkpoint(path)
        with pytest.raises(ValueError, match=str(path)):  # predict --checkpoints
            Estimator.from_checkpoints([path])
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_checkpoint(tmp_path / "nope.pt")


def test_weights_that_do_not_fit_the_network_name_the_checkpoint(tmp_path):
    ckpt = _tiny_checkpoint()
    ckpt.network = ckpt.network.replace(decoder_channels=16)
    path = save_checkpoint(ckpt, tmp_path / "mismatch.pt")
    with pytest.raises(ValueError, match="mismatch.pt.*do not fit"):
        load_network(path)


def test_broken_pretrained_weights_name_the_file(tmp_path):
    """--pretrained: a file torch cannot read is a ValueError naming it (not an UnpicklingError)."""
    bad = tmp_path / "imagenet.pth"
    bad.write_bytes(b"garbage" * 20)
    with pytest.raises(ValueError, match="pretrained weights file .*imagenet.pth"):
        build_network(NetworkConfig(backbone="resnet18", input_size=64, output_size=32, pretrained=str(bad)))
    with pytest.raises(FileNotFoundError, match="pretrained weights file not found"):
        build_network(NetworkConfig(backbone="resnet18", input_size=64, output_size=32,
                                    pretrained=str(tmp_path / "missing.pth")))


def test_model_info_dict_is_the_models_info_entry(tmp_path):
    info = _info()
    entry = info.to_dict()
    assert ModelInfo.from_dict(entry) == info
    assert list(entry)[:7] == ["diameter", "min_x", "size_x", "min_y", "size_y", "min_z", "size_z"]
    assert entry["symmetries_discrete"] == [RZ.ravel().tolist()]
    path = tmp_path / "models_info.json"
    save_models_info(path, {3: info})
    assert json.loads(path.read_text()) == {"3": entry}  # the BOP writer and the checkpoint write the same
    assert load_models_info(path)[3] == info
    plain = ModelInfo(diameter=1.0, min_xyz=[0, 0, 0], size_xyz=[1, 1, 1])
    assert set(plain.to_dict()) == {"diameter", "min_x", "size_x", "min_y", "size_y", "min_z", "size_z"}


def test_model_info_reads_the_version_1_checkpoint_form():
    legacy = {"diameter": 81.5, "min_xyz": [-30.0, -20.0, -15.5], "size_xyz": [60.0, 40.0, 31.0],
              "symmetries_discrete": [RZ.tolist()],
              "symmetries_continuous": [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 1.0, 0.0]}]}
    assert ModelInfo.from_dict(legacy) == _info()
    with pytest.raises(KeyError):
        ModelInfo.from_dict({"diameter": 1.0})


def test_find_checkpoint_prefers_best(tmp_path):
    from hccepose.model.checkpoint_files import BEST_CHECKPOINT, CHECKPOINT_NAMES, LAST_CHECKPOINT, find_checkpoint

    assert (BEST_CHECKPOINT, LAST_CHECKPOINT) == CHECKPOINT_NAMES == ("best.pt", "last.pt")
    assert find_checkpoint(tmp_path) is None
    (tmp_path / BEST_CHECKPOINT).mkdir()  # a folder of that name is no checkpoint
    assert find_checkpoint(tmp_path) is None
    (tmp_path / LAST_CHECKPOINT).write_bytes(b"")
    assert find_checkpoint(str(tmp_path)) == tmp_path / LAST_CHECKPOINT
    (tmp_path / BEST_CHECKPOINT).rmdir()
    (tmp_path / BEST_CHECKPOINT).write_bytes(b"")
    assert find_checkpoint(tmp_path) == tmp_path / BEST_CHECKPOINT
