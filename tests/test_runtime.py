"""The Estimator's runtimes and throughput paths: onnxruntime gives torch's poses, PnP threads and image batches
give the poses of one-at-a-time estimation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_inference import R_GT, T_GT, K, _box, _exact_network

from hccepose.core.errors import ConfigError
from hccepose.detect.boxes import BoxDetection
from hccepose.inference.estimator import Estimator
from hccepose.inference.runtime import OnnxPoseNetwork, check_runtime
from hccepose.model.checkpoint import load_checkpoint
from hccepose.model.export import export_pose_network
from hccepose.synth.objects import builtin_object

CKPT = Path(__file__).parent / "data" / "checkpoint_v1_lite.pt"


@pytest.fixture(scope="module")
def exact():
    mesh, info = builtin_object("drill")
    box = _box(mesh)
    net, _ = _exact_network(mesh, info, box)
    return net, box


def _rot_err_deg(R1, R2):
    return np.degrees(np.arccos(np.clip((np.trace(R1.T @ R2) - 1) / 2, -1, 1)))


def test_onnxruntime_recovers_the_pose_as_torch_does(exact):
    net, box = exact
    image = np.zeros((240, 320, 3), np.uint8)
    det = [BoxDetection(1, tuple(box), 1.0, "gt")]
    (t,) = Estimator([net]).estimate(image, K, det)
    (o,) = Estimator([net], runtime="onnxruntime").estimate(image, K, det)
    assert t.success and o.success
    assert _rot_err_deg(o.R, R_GT) < 0.5 and np.linalg.norm(o.t - T_GT) < 2.0  # the pose, as with torch
    assert _rot_err_deg(o.R, t.R) < 1e-3 and np.abs(o.t - t.t).max() < 1e-3  # and torch's pose itself
    assert np.array_equal(o.crop_mask, t.crop_mask)


def test_pnp_threads_and_image_batches_give_the_same_poses(exact):
    net, box = exact
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, (240, 320, 3), dtype=np.uint8) for _ in range(2)]
    shifted = (box[0] + 3.0, box[1] - 2.0, box[2], box[3])
    dets = [[BoxDetection(1, tuple(box), 1.0, "gt"), BoxDetection(1, shifted, 0.5, "gt")],
            [BoxDetection(1, shifted, 0.9, "gt"), BoxDetection(7, tuple(box), 1.0, "gt")]]  # 7: no network
    one = Estimator([net])
    alone = [one.estimate(im, K, d) for im, d in zip(images, dets)]
    batched = Estimator([net], pnp_threads=3, max_batch=2).estimate_batch(images, [K, K], dets)  # 2 network calls
    assert [len(a) for a in alone] == [len(b) for b in batched] == [2, 1]
    for a_list, b_list in zip(alone, batched):
        for a, b in zip(a_list, b_list):
            assert a.detection is b.detection and a.success == b.success
            np.testing.assert_array_equal(a.R, b.R)
            np.testing.assert_array_equal(a.t, b.t)


def test_estimator_from_an_onnx_file(tmp_path):
    out = tmp_path / "lite.onnx"
    export_pose_network(load_checkpoint(CKPT), out)
    est = Estimator.from_checkpoints([out], runtime="onnxruntime", runtime_threads=1)
    ref = Estimator.from_checkpoints([CKPT])
    net, ref_net = est.networks[1], ref.networks[1]
    assert isinstance(net.model, OnnxPoseNetwork)
    assert (net.scheme, net.levels, net.input_size, net.decode_levels, net.info.to_dict()) == (
        ref_net.scheme, ref_net.levels, ref_net.input_size, ref_net.decode_levels, ref_net.info.to_dict())
    crops = np.random.default_rng(1).integers(0, 256, (3, net.input_size, net.input_size, 3), dtype=np.uint8)
    for a, b in zip(est.probabilities(net, crops), ref.probabilities(ref_net, crops)):
        assert np.abs(a - b).max() < 1e-5
    with pytest.raises(ConfigError, match="runs with the runtime onnxruntime") as err:
        Estimator.from_checkpoints([out])
    assert err.value.field == "runtime"


def test_bad_runtime_options_are_named():
    with pytest.raises(ValueError, match="runtime must be one of"):
        check_runtime("tensorrt")
    with pytest.raises(ValueError, match="pnp_threads"):
        Estimator([], pnp_threads=0)
    with pytest.raises(ValueError, match="2 images but 1 camera"):
        Estimator([]).estimate_batch([np.zeros((4, 4, 3), np.uint8)] * 2, [K])


def test_predict_runtime_onnxruntime_from_an_exported_file(tmp_path):
    """``predict --image --runtime onnxruntime`` on an exported file gives the checkpoint's poses (torch)."""
    import json

    from hccepose.bop import write_rgb
    from hccepose.cli import main

    image = tmp_path / "img.png"
    write_rgb(image, np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8))
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps([{"obj_id": 1, "bbox": [40, 30, 40, 36]}, {"obj_id": 1, "bbox": [10, 12, 30, 30]}]))
    onnx_file = tmp_path / "lite.onnx"
    assert main(["export", "--checkpoint", str(CKPT), "--out", str(onnx_file)]) == 0
    common = ["predict", "--image", str(image), "--K", "150,150,64,48", "--boxes", str(boxes), "--mask-threshold",
              "0.01"]  # the test checkpoint is barely trained: a low threshold gives mask pixels to compare
    assert main(common + ["--checkpoints", str(CKPT), "--out", str(tmp_path / "t")]) == 0
    assert main(common + ["--checkpoints", str(onnx_file), "--out", str(tmp_path / "o"), "--runtime", "onnxruntime",
                          "--pnp-threads", "2"]) == 0
    runs = [json.loads((tmp_path / d / "run.json").read_text()) for d in ("t", "o")]
    assert [r["runtime"] for r in runs] == ["torch", "onnxruntime"]
    recs = [[json.loads(line) for line in (tmp_path / d / "estimates.jsonl").read_text().splitlines()]
            for d in ("t", "o")]
    assert len(recs[0]) == len(recs[1]) == 2
    for a, b in zip(*recs):
        assert a["success"] == b["success"] and a["inliers"] == b["inliers"]
        maps = [np.load(tmp_path / d / r["coords_file"]) for d, r in (("t", a), ("o", b))]
        np.testing.assert_array_equal(maps[0]["mask"], maps[1]["mask"])
        assert maps[0]["mask"].any()
        np.testing.assert_allclose(maps[0]["front_xyz"], maps[1]["front_xyz"], atol=1e-3)  # mm
        if a["success"]:
            np.testing.assert_allclose(a["t"], b["t"], atol=0.05)  # mm: float32 rounding through RANSAC
            np.testing.assert_allclose(a["R"], b["R"], atol=1e-3)
    assert main(common + ["--checkpoints", str(onnx_file), "--out", str(tmp_path / "x")]) == 2  # torch + .onnx


def test_an_onnx_estimator_runs_without_torch(tmp_path):
    """predict's modules and an Estimator of an exported file import neither torch nor torchvision (a fresh
    process), and give the pose that the checkpoint gives with torch."""
    import json
    import os
    import subprocess
    import sys

    out = tmp_path / "lite.onnx"
    export_pose_network(load_checkpoint(CKPT), out)
    K_small = np.array([[150.0, 0.0, 64.0], [0.0, 150.0, 48.0], [0.0, 0.0, 1.0]])
    image = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    np.save(tmp_path / "image.npy", image)
    code = f"""
import json, sys
import numpy as np
import hccepose.cli.predict
from hccepose.detect.boxes import BoxDetection
from hccepose.inference.estimator import Estimator
est = Estimator.from_checkpoints([{str(out)!r}], runtime="onnxruntime", runtime_threads=1, mask_threshold=0.01)
image = np.load({str(tmp_path / "image.npy")!r})
(e,) = est.estimate(image, np.array({K_small.tolist()}), [BoxDetection(1, (40.0, 30.0, 40.0, 36.0), 1.0, "given")])
print(json.dumps({{"modules": sorted(m for m in ("torch", "torchvision") if m in sys.modules),
                  "pixels": int(e.crop_mask.sum()), "front": float(np.nansum(e.front_xyz[e.crop_mask]))}}))
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["modules"] == []
    ref = Estimator.from_checkpoints([CKPT], mask_threshold=0.01)
    (r,) = ref.estimate(image, K_small, [BoxDetection(1, (40.0, 30.0, 40.0, 36.0), 1.0, "given")])
    assert got["pixels"] == int(r.crop_mask.sum()) > 0
    assert got["front"] == pytest.approx(float(np.nansum(r.front_xyz[r.crop_mask])), rel=1e-5)


def test_warmup_leaves_no_kernel_to_compile_for_a_prediction(exact):
    """After compile_kernels, estimating (every PnP strategy, and the RGB-D path with ICP) compiles nothing new."""
    from hccepose.inference.warmup import compile_kernels, kernel_signatures
    from hccepose.pnp import STRATEGIES
    from hccepose.render import render_object

    net, box = exact
    mesh, _ = builtin_object("drill")
    compile_kernels(("pnp", "rgbd"))
    before = kernel_signatures()
    assert before["hccepose.pnp.inliers._marginal_kernel"] and before["hccepose.rgbd.ransac._msac_costs"]
    image = np.zeros((240, 320, 3), np.uint8)
    depth = render_object(mesh, K, R_GT, T_GT, 320, 240).front_depth
    det = [BoxDetection(1, tuple(box), 1.0, "gt")]
    for strategy in STRATEGIES:
        (e,) = Estimator([net], strategy=strategy).estimate(image, K, det)
        assert e.success
    (e,) = Estimator([net], models={1: mesh}).estimate(image, K, det, depth=depth)
    assert e.modality == "rgbd"
    assert kernel_signatures() == before


def test_warmup_command(capsys):
    from hccepose.cli import main

    assert main(["warmup", "--parts", "pnp"]) == 0
    assert "pnp" in capsys.readouterr().out
    assert main(["warmup", "--parts", "cuda"]) == 2
    assert "--parts" in capsys.readouterr().err
