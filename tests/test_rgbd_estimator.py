"""The Estimator's RGB-D path end to end (a stand-in network with the exact codes of the GT pose, a rendered
depth image) and predict --depth over a tiny split: modality in every output, fallbacks visible."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import torch
from stand_in import R_GT, T_GT, FixedLogits, K
from stand_in import logit as _logit

from hccepose.core import codec
from hccepose.core.geometry import square_crop
from hccepose.detect.boxes import BoxDetection
from hccepose.inference.config import PredictConfig
from hccepose.inference.estimator import Estimator, ObjectNetwork
from hccepose.render import render_labels, render_object
from hccepose.synth.objects import builtin_object


@pytest.fixture(scope="module")
def case():
    """The drill at the GT pose: a network whose front codes are the labels' shifted by 4 % of the box (a biased
    prediction: its RGB pose is off), the image's depth, the box."""
    mesh, info = builtin_object("drill")
    uvw = (mesh.vertices @ R_GT.T + T_GT) @ K.T
    uv = uvw[:, :2] / uvw[:, 2:]
    lo, hi = np.floor(uv.min(0)), np.ceil(uv.max(0))
    box = (lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1])
    labels = render_labels(mesh, info, K, R_GT, T_GT, square_crop(box, 1.5), 64)
    scale = 1.04  # the network sees the object 4 % larger: its RGB pose is about 4 % too near
    front = codec.encode(codec.normalise(labels.front_xyz * scale, info), "hcce", 8)
    back = codec.encode(codec.normalise(labels.back_xyz * scale, info), "hcce", 8)
    logits = np.concatenate([np.where(labels.mask, 12.0, -12.0)[..., None], _logit(front), _logit(back)], axis=-1)
    tensor = torch.from_numpy(np.moveaxis(logits, -1, 0)[None].astype(np.float32))
    net = ObjectNetwork(obj_id=1, model=FixedLogits(tensor), info=info, scheme="hcce", levels=8, input_size=128,
                        output_size=64)
    depth = render_object(mesh, K, R_GT, T_GT, 320, 240).front_depth.astype(np.float64)
    return {"net": net, "mesh": mesh, "depth": depth, "box": box, "image": np.zeros((240, 320, 3), np.uint8)}


def test_depth_and_icp_fix_what_the_rgb_pose_gets_wrong(case):
    est = Estimator([case["net"]], seed=0, models={1: case["mesh"]})
    det = [BoxDetection(1, case["box"], 0.9)]
    rgb = est.estimate(case["image"], K, det)[0]
    assert rgb.modality == "rgb" and "depth" not in rgb.timings_ms
    assert np.linalg.norm(rgb.t - T_GT) > 10.0  # the biased codes put the RGB pose ~17 mm off
    rgbd = est.estimate(case["image"], K, det, depth=case["depth"])[0]
    assert rgbd.modality == "rgbd" and rgbd.success and rgbd.depth_fallback == ""
    assert np.linalg.norm(rgbd.t - T_GT) < 1.0  # ICP against the depth points, not the biased codes
    angle = np.degrees(np.arccos(np.clip((np.trace(rgbd.R.T @ R_GT) - 1) / 2, -1, 1)))
    assert angle < 0.5
    assert rgbd.timings_ms["depth"] > 0 and 0.5 * 0.9 < rgbd.score <= 0.9
    # without the mesh: no ICP, the 3D-3D pose of the biased codes (scaled points: within a few mm)
    plain = Estimator([case["net"]], seed=0).estimate(case["image"], K, det, depth=case["depth"])[0]
    assert plain.modality == "rgbd" and np.linalg.norm(plain.t - T_GT) < np.linalg.norm(rgb.t - T_GT)


def test_bad_depth_is_a_clear_error_or_a_logged_fallback(case, caplog):
    est = Estimator([case["net"]], seed=0, models={1: case["mesh"]})
    det = [BoxDetection(1, case["box"], 0.9)]
    with pytest.raises(ValueError, match="depth image is 160x120 but the RGB image is 320x240"):
        est.estimate(case["image"], K, det, depth=np.ones((120, 160)))
    rgb = est.estimate(case["image"], K, det)[0]
    for depth, words in ((np.zeros((240, 320)), "0 of"), (case["depth"] * 10, "wrong depth_scale")):
        with caplog.at_level(logging.WARNING, logger="hccepose.inference.estimator"):
            caplog.clear()
            out = est.estimate(case["image"], K, det, depth=depth)[0]
        assert out.modality == "rgb" and words in out.depth_fallback and words in caplog.text
        assert np.array_equal(out.t, rgb.t) and out.success == rgb.success  # the RGB pose, as without depth


def test_predict_with_depth_writes_rgbd_results(tmp_path, case):
    from tiny import tiny_dataset

    from hccepose.inference.predict import predict_split

    root = tiny_dataset(tmp_path / "ds", {"test": 1}, images_per_scene=2)
    # an object-1 network that sees nothing useful: the point is the files, not the poses
    est = Estimator([case["net"]], seed=0)
    out = predict_split(PredictConfig(dataset=root, out=tmp_path / "pred", gt_boxes=True, depth=True,
                                      progress=False, threads="1"), est)
    assert out.results_csv.name.startswith("hccepose-rgbd_")  # the method names the modality (BOP RGB-D track)
    run = json.loads((tmp_path / "pred" / "run.json").read_text())
    assert run["modality"] == "rgbd" and run["depth_fallbacks"] >= 0
    records = [json.loads(line) for line in (tmp_path / "pred" / "estimates.jsonl").read_text().splitlines()]
    assert records and all(r["modality"] in ("rgb", "rgbd") for r in records)
    assert sum(r["modality"] == "rgb" for r in records) == run["depth_fallbacks"]


def test_the_report_states_the_modality():
    from hccepose.report.run_info import modality_text

    assert modality_text({"modality": "rgbd", "depth_fallbacks": 3}).startswith("RGB-D")
    assert "3 estimate(s) fell back" in modality_text({"modality": "rgbd", "depth_fallbacks": 3})
    assert modality_text({"modality": "rgb"}) == "RGB only (no depth image used)"
    assert "before predict took depth" in modality_text({}) and "before" in modality_text(None)


def test_predict_depth_bad_inputs_fall_back_visibly(tmp_path, case, caplog, capsys):
    """A depth_scale 10x off and a depth image of another size: every estimate keeps its RGB pose, says why,
    and run.json counts them; --depth with --image is a one-line error."""
    from tiny import tiny_dataset

    from hccepose import cli
    from hccepose.bop.images import write_depth
    from hccepose.inference.predict import predict_split

    root = tiny_dataset(tmp_path / "ds", {"test": 1}, images_per_scene=2)
    scene = root / "test" / "000000"
    cams = json.loads((scene / "scene_camera.json").read_text())
    for cam in cams.values():
        cam["depth_scale"] *= 10.0  # the file says 1 mm units, the PNG holds 0.1 mm units
    (scene / "scene_camera.json").write_text(json.dumps(cams))
    write_depth(scene / "depth" / "000001.png", np.full((60, 80), 500.0), 1.0)  # image 1: another size
    est = Estimator([case["net"]], seed=0)
    with caplog.at_level(logging.WARNING):
        predict_split(PredictConfig(dataset=root, out=tmp_path / "pred", gt_boxes=True, depth=True, progress=False,
                                    threads="1"), est)
    records = [json.loads(line) for line in (tmp_path / "pred" / "estimates.jsonl").read_text().splitlines()]
    by_image = {r["im_id"]: r for r in records}
    assert by_image[0]["modality"] == "rgb" and "wrong depth_scale" in by_image[0]["depth_fallback"]
    assert by_image[1]["modality"] == "rgb" and "depth not read" in by_image[1]["depth_fallback"]
    assert "80x60" in by_image[1]["depth_fallback"] and "depth not used" in caplog.text
    run = json.loads((tmp_path / "pred" / "run.json").read_text())
    assert run["depth_fallbacks"] == len(records) == 2
    code = cli.main(["predict", "--checkpoints", str(root), "--image", str(scene / "rgb" / "000000.png"), "--K",
                     "500,500,80,60", "--boxes", str(scene / "scene_gt.json"), "--out", str(tmp_path / "p2"),
                     "--depth"])
    assert code == 2 and "--depth reads the split's depth/ images" in capsys.readouterr().err


def test_depth_poses_do_not_depend_on_pnp_threads(case):
    dets = [BoxDetection(1, case["box"], 0.9), BoxDetection(1, case["box"], 0.8)]
    one = Estimator([case["net"]], seed=0, models={1: case["mesh"]}).estimate(case["image"], K, dets,
                                                                              depth=case["depth"])
    two = Estimator([case["net"]], seed=0, models={1: case["mesh"]}, pnp_threads=2).estimate(
        case["image"], K, dets, depth=case["depth"])
    for a, b in zip(one, two):
        assert a.modality == b.modality == "rgbd" and np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t)
