"""ONNX export (hccepose.model.export, hccepose export): the file alone runs the network, its outputs are
torch's within float32 rounding, and its metadata is the checkpoint's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from hccepose.cli import main
from hccepose.core.images import normalise_images
from hccepose.inference import runtime
from hccepose.inference.runtime import OnnxPoseNetwork
from hccepose.model import export
from hccepose.model.checkpoint import build_model, load_checkpoint
from hccepose.model.decode import output_probabilities

CKPT = Path(__file__).parent / "data" / "checkpoint_v1_lite.pt"

#: largest |torch - onnxruntime| of a probability (float32 rounding; measured 6e-8)
PROB_TOL = 1e-5


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "lite.onnx"
    assert main(["export", "--checkpoint", str(CKPT), "--out", str(out)]) == 0
    return out


def test_runtime_reads_the_exporters_tags():
    assert (runtime.METADATA_KEY, runtime.POSE_FORMAT) == (export.METADATA_KEY, export.POSE_FORMAT)
    assert export.EXPORT_VERSION in runtime.READ_VERSIONS


@pytest.mark.parametrize("batch", [1, 5])  # the tracing example has 2: the batch axis is dynamic
def test_onnxruntime_outputs_equal_torch(exported, batch):
    ckpt = load_checkpoint(CKPT)
    net = OnnxPoseNetwork(exported, threads=1)
    s = ckpt.input_size
    crops = np.random.default_rng(batch).integers(0, 256, (batch, s, s, 3), dtype=np.uint8)
    mask, codes = net(crops)
    with torch.inference_mode():
        logits = build_model(ckpt)(normalise_images(torch.from_numpy(crops), channels_last=True))
    mask_t, codes_t = output_probabilities(logits, ckpt.network.code_channels)
    assert mask.shape == (batch, s // 2, s // 2) and codes.shape == codes_t.shape
    assert np.abs(mask - mask_t).max() < PROB_TOL
    assert np.abs(codes - codes_t).max() < PROB_TOL


def test_metadata_is_the_checkpoints(exported):
    ckpt = load_checkpoint(CKPT)
    meta = OnnxPoseNetwork(exported).metadata
    assert meta["obj_id"] == ckpt.obj_id and meta["scheme"] == ckpt.scheme and meta["levels"] == ckpt.levels
    assert meta["decode_levels"] == ckpt.decode_levels and meta["crop_scale"] == ckpt.crop_scale
    assert (meta["input_size"], meta["output_size"]) == (ckpt.input_size, ckpt.output_size)
    assert meta["model_info"] == ckpt.info.to_dict()
    assert meta["network"]["backbone"] == ckpt.network.backbone


def test_int8_keeps_the_metadata_and_stays_close(tmp_path, exported):
    out = tmp_path / "int8.onnx"
    assert main(["export", "--checkpoint", str(CKPT), "--out", str(out), "--int8"]) == 0
    q, f = OnnxPoseNetwork(out, threads=1), OnnxPoseNetwork(exported, threads=1)
    assert q.quantized and not f.quantized and q.metadata["obj_id"] == f.metadata["obj_id"]
    crops = np.random.default_rng(0).integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    diff = np.abs(q(crops)[1] - f(crops)[1])
    assert 0 < diff.max() < 0.05  # quantised: different, but by little


def test_export_refuses_to_overwrite_and_names_bad_files(tmp_path, exported, capsys):
    assert main(["export", "--checkpoint", str(CKPT), "--out", str(exported)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["export", "--checkpoint", str(CKPT), "--out", str(tmp_path / "x.pt")]) == 2
    assert ".onnx" in capsys.readouterr().err
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="junk.onnx"):
        OnnxPoseNetwork(junk)


def test_an_onnx_file_without_our_metadata_is_named(tmp_path, exported):
    model = onnx.load(exported)
    del model.metadata_props[:]
    bare = tmp_path / "bare.onnx"
    onnx.save(model, bare)
    with pytest.raises(ValueError, match="bare.onnx.*not an hccepose ONNX export"):
        OnnxPoseNetwork(bare)


def test_detector_export_gives_the_torch_detectors_outputs(tmp_path):
    from hccepose.detect.checkpoint import save_detector_checkpoint
    from hccepose.detect.export import OnnxDetectorNet, load_detector
    from hccepose.detect.network import DetectorConfig, build_detector

    cfg = DetectorConfig(obj_ids=(3, 5), neck_channels=16)
    torch.manual_seed(0)
    net = build_detector(cfg).eval()
    save_detector_checkpoint(tmp_path / "detector.pt", net, cfg, step=7)
    out = tmp_path / "det.onnx"
    assert main(["export", "--detector", str(tmp_path), "--out", str(out)]) == 0
    onnx_net = OnnxDetectorNet(out, threads=1)
    assert onnx_net.config == cfg and onnx_net.metadata["step"] == 7
    x = torch.randn(1, 3, 96, 160)  # another size than the tracing example's: H and W are dynamic
    with torch.inference_mode():
        heat, dist = net(x)
    heat_o, dist_o = onnx_net(x)
    assert heat_o.shape == heat.shape == (1, 2, 24, 40)
    assert (heat_o - heat).abs().max() < 1e-4 and (dist_o - dist).abs().max() < 1e-3
    image = np.random.default_rng(0).integers(0, 256, (120, 200, 3), dtype=np.uint8)
    a = load_detector(tmp_path, min_score=0.0, max_dets=5).detect(image)
    b = load_detector(out, min_score=0.0, max_dets=5).detect(image)
    assert len(a) == len(b) == 5 and {d.obj_id for d in b} <= {3, 5}
    np.testing.assert_allclose(sorted(d.score for d in a), sorted(d.score for d in b), atol=1e-5)
    with pytest.raises(ValueError, match="lite.onnx.*not an hccepose detector export"):
        OnnxDetectorNet(_pose_file(tmp_path))


def _pose_file(tmp_path: Path) -> Path:
    path = tmp_path / "lite.onnx"
    export.export_pose_network(load_checkpoint(CKPT), path)
    return path


def test_static_int8_runs_int8_kernels_and_stays_close(tmp_path, exported):
    """Static int8 from calibration crops: QLinearConv operators, the metadata kept and tagged, outputs near
    float32's on the calibration crops' kind of input; bad calibration input is named."""
    from tiny import tiny_dataset

    from hccepose.inference.calibrate import calibration_crops

    ckpt = load_checkpoint(CKPT)
    ds = tiny_dataset(tmp_path / "ds", {"val": 1}, images_per_scene=3, width=96, height=72, distractors=0)
    crops = calibration_crops(ds, "val", 1, ckpt.input_size, ckpt.crop_scale, count=8)
    assert crops.dtype == np.uint8 and crops.shape == (3, ckpt.input_size, ckpt.input_size, 3)  # 3 images, 1 box
    out = tmp_path / "int8s.onnx"
    assert main(["export", "--checkpoint", str(CKPT), "--out", str(out), "--int8", "static", "--calibration",
                 str(ds), "--calibration-crops", "8"]) == 0
    ops = {n.op_type for n in onnx.load(out).graph.node}
    assert "QLinearConv" in ops and "Conv" not in ops
    q, f = OnnxPoseNetwork(out, threads=1), OnnxPoseNetwork(exported, threads=1)
    assert q.metadata["quantization"] == "static-int8" and q.metadata["obj_id"] == f.metadata["obj_id"]
    (mq, cq), (mf, cf) = q(crops), f(crops)
    assert 0 < np.abs(cq - cf).mean() < 0.05 and np.abs(mq - mf).mean() < 0.05
    with pytest.raises(ValueError, match="calibration must be uint8"):
        export.quantize_int8_static(exported.read_bytes(), crops.astype(np.float32))
    assert main(["export", "--checkpoint", str(CKPT), "--out", str(tmp_path / "x.onnx"), "--int8", "static"]) == 2
    with pytest.raises(ValueError, match="no GT box of object 5"):
        calibration_crops(ds, "val", 5, ckpt.input_size)


def test_detector_static_int8_stays_near_float32(tmp_path):
    """export --detector --int8 static: QLinearConv operators, the detector config kept, heatmaps near float32's
    on images like the calibration ones."""
    from tiny import tiny_dataset

    from hccepose.detect.checkpoint import save_detector_checkpoint
    from hccepose.detect.export import OnnxDetectorNet
    from hccepose.detect.network import DetectorConfig, build_detector
    from hccepose.inference.calibrate import calibration_images

    cfg = DetectorConfig(obj_ids=(1,), neck_channels=16)
    torch.manual_seed(0)
    save_detector_checkpoint(tmp_path / "detector.pt", build_detector(cfg).eval(), cfg, step=3)
    ds = tiny_dataset(tmp_path / "ds", {"val": 1}, images_per_scene=3, width=96, height=72, distractors=0)
    fp32, int8 = tmp_path / "det.onnx", tmp_path / "det8.onnx"
    assert main(["export", "--detector", str(tmp_path), "--out", str(fp32)]) == 0
    assert main(["export", "--detector", str(tmp_path), "--out", str(int8), "--int8", "static", "--calibration",
                 str(ds), "--calibration-crops", "3"]) == 0
    assert "QLinearConv" in {n.op_type for n in onnx.load(int8).graph.node}
    f, q = OnnxDetectorNet(fp32, threads=1), OnnxDetectorNet(int8, threads=1)
    assert q.config == cfg and q.metadata["quantization"] == "static-int8"
    from hccepose.detect.export import load_onnx_detector

    x = load_onnx_detector(fp32)._input(calibration_images(ds, "val", 1)[0])[0]
    (hf, df), (hq, dq) = f(x), q(x)
    assert 0 < (torch.sigmoid(hq) - torch.sigmoid(hf)).abs().mean() < 0.05
    assert ((dq - df).abs().mean() / df.abs().mean()) < 0.1
    assert main(["export", "--detector", str(tmp_path), "--out", str(tmp_path / "x.onnx"), "--int8"]) == 2
