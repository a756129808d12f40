"""BOP format I/O: exact round trips, validation errors, lazy dataset access."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hccepose.bop import (
    BopDataset,
    BopFormatError,
    BopScene,
    CameraInfo,
    ContinuousSymmetry,
    Detection,
    GTInfo,
    GTInstance,
    InstanceRef,
    ModelInfo,
    PoseResult,
    TestTarget,
    load_camera_json,
    load_detections,
    load_models_info,
    load_results_csv,
    load_scene_camera,
    load_scene_gt,
    load_scene_gt_info,
    load_test_targets,
    mask_to_rle,
    parse_results_filename,
    read_depth,
    read_mask,
    read_rgb,
    results_filename,
    rle_to_mask,
    save_camera_json,
    save_detections,
    save_models_info,
    save_results_csv,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
    save_test_targets,
    write_depth,
    write_mask,
    write_rgb,
)


def _rot(seed: int) -> np.ndarray:
    return Rotation.random(random_state=seed).as_matrix()


def _gt_info(rng: np.random.Generator, visib: float) -> GTInfo:
    x, y = (int(v) for v in rng.integers(0, 500, 2))
    return GTInfo((x, y, 40, 31), (x + 2, y, 30, 31), 1000, 990, int(1000 * visib), visib)


# ------------------------------------------------------------------------------------------ JSON file round trips


def test_models_info_round_trip(tmp_path: Path) -> None:
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    flip[:3, 3] = [0.0, 0.0, 2.5]  # a flip with a mm translation
    infos = {
        1: ModelInfo(172.0634, [-37.9343, -38.7991, -45.8845], [75.8686, 77.5982, 91.769]),
        5: ModelInfo(
            100.1 / 3, [-10.0, -10.0, -20.0], [20.0, 20.0, 40.0], symmetries_discrete=[flip],
            symmetries_continuous=[ContinuousSymmetry(axis=[0, 0, 1], offset=[0.0, 0.1, 0.0])],
        ),
    }
    path = tmp_path / "models" / "models_info.json"
    save_models_info(path, infos)
    raw = json.loads(path.read_text())
    assert set(raw) == {"1", "5"}
    assert raw["1"]["min_y"] == -38.7991 and raw["1"]["size_z"] == 91.769
    assert "symmetries_discrete" not in raw["1"]
    assert raw["5"]["symmetries_discrete"][0] == [-1.0, 0, 0, 0, 0, -1.0, 0, 0, 0, 0, 1, 2.5, 0, 0, 0, 1]
    assert raw["5"]["symmetries_continuous"] == [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.1, 0.0]}]
    back = load_models_info(path)
    assert back == infos
    assert back[5].diameter == 100.1 / 3  # exact float
    assert back[5].is_symmetric and not back[1].is_symmetric
    assert back[5].symmetries_discrete[0].shape == (4, 4) and back[5].symmetries_discrete[0][2, 3] == 2.5


def test_models_info_errors(tmp_path: Path) -> None:
    path = tmp_path / "models_info.json"
    path.write_text(json.dumps({"3": {"diameter": 10, "min_x": 0, "min_y": 0, "size_x": 1, "size_y": 1,
                                      "size_z": 1}}))
    with pytest.raises(BopFormatError, match=r"models_info.json: object 3: missing field 'min_z'"):
        load_models_info(path)
    entry = {"diameter": 10, "min_x": 0, "min_y": 0, "min_z": 0, "size_x": 1, "size_y": 1, "size_z": 1,
             "symmetries_discrete": [[1] * 15]}
    path.write_text(json.dumps({"3": entry}))
    with pytest.raises(BopFormatError, match=r"symmetries_discrete\[0\]' must be a list of 16 numbers, got 15"):
        load_models_info(path)
    with pytest.raises(BopFormatError, match="file not found"):
        load_models_info(tmp_path / "nope.json")


def test_camera_json_round_trip(tmp_path: Path) -> None:
    cam = CameraInfo(K=[[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]], depth_scale=0.1,
                     width=640, height=480)
    save_camera_json(tmp_path / "camera.json", cam)
    raw = json.loads((tmp_path / "camera.json").read_text())
    assert raw == {"cx": 325.2611, "cy": 242.04899, "depth_scale": 0.1, "fx": 572.4114, "fy": 573.57043,
                   "height": 480, "width": 640}
    assert load_camera_json(tmp_path / "camera.json") == cam


def test_scene_camera_gt_gt_info_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    K = np.array([[600.5, 0, 320.25], [0, 601.125, 240.75], [0, 0, 1]])
    cams = {
        0: CameraInfo(K, depth_scale=0.1),
        7: CameraInfo(np.diag([1.5, 1.5, 1.0]) @ K, depth_scale=1.0, R_w2c=_rot(1), t_w2c=[1.5, -2.25, 1000.0 / 3],
                      width=1280, height=960),
    }
    gts = {0: [GTInstance(1, _rot(2), [10.1, -20.2, 800.3]), GTInstance(5, _rot(3), [0.0, 0.0, 1e3 / 7])],
           7: []}
    infos = {0: [_gt_info(rng, 0.75), _gt_info(rng, 1 / 3)], 7: []}
    save_scene_camera(tmp_path / "scene_camera.json", cams)
    save_scene_gt(tmp_path / "scene_gt.json", gts)
    save_scene_gt_info(tmp_path / "scene_gt_info.json", infos)
    raw = json.loads((tmp_path / "scene_gt.json").read_text())
    assert list(raw) == ["0", "7"] and len(raw["0"][0]["cam_R_m2c"]) == 9
    assert raw["0"][0]["cam_R_m2c"][:3] == list(gts[0][0].R[0])  # row-major
    assert load_scene_camera(tmp_path / "scene_camera.json") == cams
    assert load_scene_gt(tmp_path / "scene_gt.json") == gts
    assert load_scene_gt_info(tmp_path / "scene_gt_info.json") == infos


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ({"0": {"depth_scale": 1.0}}, r"scene_camera.json: image 0: missing field 'cam_K'"),
        ({"0": {"cam_K": [1, 0, 0, 0, 1, 0, 0, 0]}}, r"image 0: field 'cam_K' must be a list of 9 numbers, got 8"),
        ({"x": {"cam_K": [1] * 9}}, r"key 'x' is not an integer id"),
        ({"0": {"cam_K": [-5, 0, 3, 0, 5, 3, 0, 0, 1]}}, r"image 0: field 'cam_K' must be .* with fx, fy > 0"),
        ({"0": {"cam_K": [5, 0, 3, 0, 5, 3, 0, 0, 2]}}, r"image 0: field 'cam_K' must be \[\[fx, s, cx\]"),
    ],
)
def test_scene_camera_errors(tmp_path: Path, content: dict, message: str) -> None:
    (tmp_path / "scene_camera.json").write_text(json.dumps(content))
    with pytest.raises(BopFormatError, match=message):
        load_scene_camera(tmp_path / "scene_camera.json")


def test_scene_gt_errors(tmp_path: Path) -> None:
    path = tmp_path / "scene_gt.json"
    path.write_text(json.dumps({"3": [{"obj_id": 1, "cam_R_m2c": [1.0] * 8, "cam_t_m2c": [0, 0, 1]}]}))
    with pytest.raises(BopFormatError, match=r"scene_gt.json: image 3, instance 0: field 'cam_R_m2c' must be a list "
                                             r"of 9 numbers, got 8"):
        load_scene_gt(path)
    path.write_text('{"3": [{"obj_id": 1, "cam_R_m2c": [1,0,0,0,1,0,0,0,1], "cam_t_m2c": [0, NaN, 1]}]}')
    with pytest.raises(BopFormatError, match=r"image 3, instance 0: field 'cam_t_m2c' contains NaN"):
        load_scene_gt(path)
    path.write_text("{not json")
    with pytest.raises(BopFormatError, match="scene_gt.json: not valid JSON"):
        load_scene_gt(path)
    with pytest.raises(BopFormatError, match=r"image 0, instance 0: field 'cam_t_m2c' contains NaN"):
        save_scene_gt(tmp_path / "out.json", {0: [GTInstance(1, np.eye(3), [0.0, np.nan, 1.0])]})


def test_test_targets_round_trip(tmp_path: Path) -> None:
    targets = [TestTarget(48, 1, 1, 1), TestTarget(48, 1, 5, 2), TestTarget(2, 1000, 15, 3)]
    save_test_targets(tmp_path / "test_targets_bop19.json", targets)
    assert json.loads((tmp_path / "test_targets_bop19.json").read_text())[1] == {
        "scene_id": 48, "im_id": 1, "obj_id": 5, "inst_count": 2}
    assert load_test_targets(tmp_path / "test_targets_bop19.json") == targets


# ------------------------------------------------------------------------------------------ results CSV


def _results() -> list[PoseResult]:
    return [
        PoseResult(1, 3, 5, 0.875, _rot(10), [1.25, -3.5, 812.0625], 0.1234),
        PoseResult(1, 3, 6, 0.5, _rot(11), [0.1, 0.2, 0.3], 0.1234),
        PoseResult(2, 0, 5, 1 / 3, _rot(12), [-100.0, 0.0, 1e3 / 7], -1),
    ]


def test_results_csv_round_trip(tmp_path: Path) -> None:
    path = tmp_path / results_filename("hccepose", "lmo", "test")
    save_results_csv(path, _results())
    lines = path.read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time"
    fields = lines[1].split(",")
    assert len(fields) == 7 and len(fields[4].split(" ")) == 9 and len(fields[5].split(" ")) == 3
    assert float(fields[4].split(" ")[1]) == _results()[0].R[0, 1]  # row-major
    assert load_results_csv(path) == _results()


def _csv(tmp_path: Path, rows: list[str]) -> Path:
    path = tmp_path / "m_lmo-test.csv"
    path.write_text("\n".join(["scene_id,im_id,obj_id,score,R,t,time", *rows]) + "\n")
    return path


_I = "1 0 0 0 1 0 0 0 1"


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        ([f"1,3,5,0.9,{_I},0 0 500,0.1,extra"], r"line 2: expected 7 fields .*got 8"),
        ([f"1,3,5,0.9,{_I},0 0 500,0.1", f"1,3,6,0.8,{_I},0 0 400,0.2"],
         r"line 3: field 'time' is 0.2 but .*line 2 gives 0.1 for the same image"),
        (["1,3,5,0.9,1 0 0 0 1 0 0 0,0 0 500,0.1"], r"line 2: field 'R' must hold 9 space-separated numbers, got 8"),
        (["1,3,5,0.9,1 0 0 0 2 0 0 0 1,0 0 500,0.1"], r"line 2: field 'R' is not orthonormal"),
        (["1,3,5,0.9,-1 0 0 0 1 0 0 0 1,0 0 500,0.1"], r"line 2: field 'R' is not a rotation \(det = -1\)"),
        ([f"1,3,5,0.9,{_I},0 nan 500,0.1"], r"line 2: field 't' contains NaN"),
        ([f"1,3,5,0.9,{_I},0 0 abc,0.1"], r"line 2: field 't' is not numeric"),
        ([f"x,3,5,0.9,{_I},0 0 500,0.1"], r"line 2: field 'scene_id' must be an integer"),
    ],
)
def test_results_csv_rejections(tmp_path: Path, rows: list[str], message: str) -> None:
    path = _csv(tmp_path, rows)
    with pytest.raises(BopFormatError, match=message) as info:
        load_results_csv(path)
    assert str(path) in str(info.value)


def test_results_csv_accepts_same_time_and_rejects_bad_header(tmp_path: Path) -> None:
    path = _csv(tmp_path, [f"1,3,5,0.9,{_I},0 0 500,0.1", f"1,3,6,0.8,{_I},0 0 400,0.1", f"1,4,6,0.8,{_I},0 0 4,-1"])
    assert [r.time for r in load_results_csv(path)] == [0.1, 0.1, -1.0]
    path.write_text("scene_id,im_id,obj_id,score,R,t\n")
    with pytest.raises(BopFormatError, match="line 1: header must be"):
        load_results_csv(path)


def test_results_csv_write_rejects(tmp_path: Path) -> None:
    bad = PoseResult(1, 3, 5, 0.9, np.eye(3), [0.0, np.nan, 500.0], 0.1)
    with pytest.raises(BopFormatError, match=r"result 0 .*field 't' contains NaN"):
        save_results_csv(tmp_path / "a.csv", [bad])
    two_times = [PoseResult(1, 3, 5, 0.9, np.eye(3), [0, 0, 1], 0.1),
                 PoseResult(1, 3, 6, 0.9, np.eye(3), [0, 0, 1], 0.2)]
    with pytest.raises(BopFormatError, match="one time per image"):
        save_results_csv(tmp_path / "a.csv", two_times)
    assert not (tmp_path / "a.csv").exists()


def test_results_filename() -> None:
    assert results_filename("hccepose", "lmo", "test") == "hccepose_lmo-test.csv"
    assert results_filename("hcce-pose-bf", "tless", "test", "primesense") == "hcce-pose-bf_tless-test-primesense.csv"
    assert parse_results_filename("hcce-pose-bf_tless-test-primesense.csv") == ("hcce-pose-bf", "tless", "test",
                                                                               "primesense")
    assert parse_results_filename("a_b-c.csv") == ("a", "b", "c", None)
    with pytest.raises(ValueError, match=r"method 'hcce_pose' .*no '_'"):
        results_filename("hcce_pose", "lmo", "test")
    with pytest.raises(ValueError, match="dataset"):
        results_filename("m", "lm-o", "test")


# ------------------------------------------------------------------------------------------ detections / RLE


def test_rle_round_trip_random_and_border() -> None:
    rng = np.random.default_rng(3)
    mask = rng.random((37, 53)) > 0.6
    rle = mask_to_rle(mask)
    assert isinstance(rle["counts"], str) and rle["size"] == [37, 53]
    np.testing.assert_array_equal(rle_to_mask(rle), mask)
    border = np.zeros((20, 30), bool)
    border[0, :] = border[:, -1] = True
    border[-3:, :4] = True
    np.testing.assert_array_equal(rle_to_mask(mask_to_rle(border)), border)
    # uncompressed COCO RLE (column-major run lengths, starting with zeros): 2x2 with the right column set
    np.testing.assert_array_equal(rle_to_mask({"counts": [2, 2], "size": [2, 2]}), [[False, True], [False, True]])


def test_detections_round_trip(tmp_path: Path) -> None:
    mask = np.zeros((48, 64), bool)
    mask[10:20, 5:40] = True
    dets = [
        Detection(1, 3, 5, 0.93, (5.0, 10.0, 35.0, 10.0), mask_to_rle(mask), 0.25),
        Detection(1, 3, 8, 1 / 3, (0.5, 1.25, 2.0, 3.0), None, 0.25),
    ]
    path = tmp_path / "dets.json"
    save_detections(path, dets)
    raw = json.loads(path.read_text())
    assert raw[0]["bbox"] == [5.0, 10.0, 35.0, 10.0] and isinstance(raw[0]["segmentation"]["counts"], str)
    assert "segmentation" not in raw[1]
    back = load_detections(path)
    assert back == dets
    np.testing.assert_array_equal(back[0].mask(), mask)
    raw[1]["bbox"] = [1, 2, 3]
    path.write_text(json.dumps(raw))
    with pytest.raises(BopFormatError, match=r"dets.json: item 1: field 'bbox' must be \[x, y, w, h\]"):
        load_detections(path)


# ------------------------------------------------------------------------------------------ images


def test_depth_scale_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    depth = np.round(rng.uniform(300.0, 6000.0, (31, 47)), 1)  # multiples of 0.1 mm
    depth[0, 0] = 0.0
    write_depth(tmp_path / "d.png", depth, depth_scale=0.1)
    back = read_depth(tmp_path / "d.png", depth_scale=0.1)
    assert back.dtype == np.float32 and back.shape == (31, 47)
    np.testing.assert_array_equal(back, depth.astype(np.float32))
    raw = read_depth(tmp_path / "d.png")  # depth_scale 1: the stored 16-bit integers
    np.testing.assert_array_equal(raw, np.rint(depth * 10))
    with pytest.raises(BopFormatError, match="outside the 16-bit range"):
        write_depth(tmp_path / "e.png", depth, depth_scale=0.01)  # 6000 mm / 0.01 > 65535


def test_rgb_gray_and_mask_io(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, (17, 23, 3), dtype=np.uint8)
    write_rgb(tmp_path / "a.png", rgb)
    np.testing.assert_array_equal(read_rgb(tmp_path / "a.png"), rgb)  # channel order preserved
    flat = np.zeros((16, 16, 3), np.uint8)
    flat[..., 0] = 200  # pure red survives jpg within a few levels
    write_rgb(tmp_path / "a.jpg", flat, jpg_quality=100)
    back = read_rgb(tmp_path / "a.jpg").astype(int)
    assert abs(back[..., 0] - 200).max() <= 3 and back[..., 1:].max() <= 3
    gray = rng.integers(0, 256, (9, 11), dtype=np.uint8)
    write_rgb(tmp_path / "g.png", gray)
    g3 = read_rgb(tmp_path / "g.png")
    assert g3.shape == (9, 11, 3) and g3.dtype == np.uint8
    for c in range(3):
        np.testing.assert_array_equal(g3[..., c], gray)
    mask = rng.random((13, 7)) > 0.5
    write_mask(tmp_path / "m.png", mask)
    m = read_mask(tmp_path / "m.png")
    assert m.dtype == bool
    np.testing.assert_array_equal(m, mask)
    with pytest.raises(BopFormatError, match="image file not found"):
        read_rgb(tmp_path / "missing.png")


# ------------------------------------------------------------------------------------------ dataset access


def _make_dataset(root: Path, n_scenes: int = 3, n_images: int = 4, split: str = "train_pbr") -> None:
    """Scenes 1..n with images 0..n_images-1, 2 instances each; visib_fract (im + gt_id) / 8."""
    rng = np.random.default_rng(5)
    K = np.array([[500.0, 0, 32.0], [0, 500.0, 24.0], [0, 0, 1]])
    save_camera_json(root / "camera.json", CameraInfo(K, 0.1, width=64, height=48))
    save_models_info(root / "models" / "models_info.json", {1: ModelInfo(10.0, [-1, -1, -1], [2, 2, 2]),
                                                             2: ModelInfo(20.0, [-2, -2, -2], [4, 4, 4])})
    for s in range(1, n_scenes + 1):
        sdir = root / split / f"{s:06d}"
        ims = range(n_images)
        save_scene_camera(sdir / "scene_camera.json", {i: CameraInfo(K, depth_scale=0.1) for i in ims})
        save_scene_gt(sdir / "scene_gt.json", {i: [GTInstance(1, _rot(i), [0, 0, 500.0 + i]),
                                                    GTInstance(2, _rot(i + 9), [5, 0, 600.0])] for i in ims})
        save_scene_gt_info(sdir / "scene_gt_info.json",
                            {i: [_gt_info(rng, (i + g) / 8) for g in range(2)] for i in ims})


def test_dataset_access_and_visib_filter(tmp_path: Path) -> None:
    _make_dataset(tmp_path)
    ds = BopDataset(tmp_path)
    assert ds.models_dir == tmp_path / "models" and ds.models_eval_dir == tmp_path / "models_eval"
    assert ds.model_path(2) == tmp_path / "models" / "obj_000002.ply"
    assert ds.models_info[2].diameter == 20.0
    assert ds.camera.width == 64 and ds.split_names == ["train_pbr"]
    split = ds.split("train_pbr")
    assert (split.split, split.split_type) == ("train", "pbr")
    assert split.scene_ids == [1, 2, 3]
    scene = split.scene(2)
    assert scene.image_ids == [0, 1, 2, 3]
    assert scene.camera(1).depth_scale == 0.1
    assert scene.gt(3)[0].obj_id == 1 and scene.gt(3)[0].t[2] == 503.0
    np.testing.assert_array_equal(scene.gt(3)[1].R, _rot(12))
    assert scene.gt_info(2)[1].visib_fract == 3 / 8
    assert len(list(split.instances())) == 3 * 4 * 2
    # visib = (im + gt_id)/8 for im in 0..3, gt_id in 0..1 -> values 0..4/8; >= 0.25 keeps (im+g) >= 2: 5 per scene
    assert len(list(split.instances(min_visib_fract=0.25))) == 3 * 5
    obj2 = list(split.instances(obj_id=2, min_visib_fract=0.25))
    assert len(obj2) == 3 * 3 and all(r.obj_id == 2 and r.gt_id == 1 for r in obj2)
    assert obj2[0] == InstanceRef(scene_id=1, im_id=1, gt_id=1, obj_id=2)
    with pytest.raises(BopFormatError, match="no scene folder 000009"):
        split.scene(9)
    with pytest.raises(BopFormatError, match="scene_camera.json: no entry for image 99"):
        scene.camera(99)


def test_lazy_loading(tmp_path: Path) -> None:
    _make_dataset(tmp_path)
    split = BopDataset(tmp_path).split("train_pbr")
    for s in (2, 3):
        for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
            (split.path / f"{s:06d}" / name).write_text("{corrupt")
    assert split.scene_ids == [1, 2, 3]  # listing scenes reads no JSON
    scene2 = split.scene(2)  # nor does opening a scene
    assert len(list(split.scene(1).instances(min_visib_fract=0.1))) == 7
    assert split.scene(1).gt(0)[0].obj_id == 1
    with pytest.raises(BopFormatError, match=r"000002/scene_gt.json: not valid JSON"):
        scene2.gt(0)
    # cached after the first read: deleting the file does not matter any more
    (split.path / "000001" / "scene_gt.json").unlink()
    assert split.scene(1).gt(1)[1].obj_id == 2


def test_scene_images(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    sdir = tmp_path / "test_primesense" / "000004"
    K = np.eye(3)
    save_scene_camera(sdir / "scene_camera.json", {0: CameraInfo(K, 0.1), 1: CameraInfo(K, 1.0),
                                                    2: CameraInfo(K, 1.0)})
    rgb0 = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    write_rgb(sdir / "rgb" / "000000.png", rgb0)
    write_rgb(sdir / "rgb" / "000001.jpg", rng.integers(0, 256, (40, 50, 3), dtype=np.uint8))  # other size
    depth = np.full((20, 30), 1234.5)
    write_depth(sdir / "depth" / "000000.png", depth, 0.1)
    mask = np.zeros((20, 30), bool)
    mask[3:9, 0:4] = True
    write_mask(sdir / "mask_visib" / "000000_000001.png", mask)
    scene = BopScene(sdir)
    assert scene.scene_id == 4 and scene.image_ids == [0, 1, 2]
    assert scene.rgb_path(1).name == "000001.jpg"
    np.testing.assert_array_equal(scene.read_rgb(0), rgb0)
    assert scene.read_rgb(1).shape == (40, 50, 3)
    np.testing.assert_array_equal(scene.read_depth(0), np.float32(1234.5))
    np.testing.assert_array_equal(scene.read_mask_visib(0, 1), mask)
    assert scene.mask_path(0, 1) == sdir / "mask" / "000000_000001.png"
    with pytest.raises(BopFormatError, match=r"image 2 has no file rgb/000002\.\*"):
        scene.rgb_path(2)
    with pytest.raises(BopFormatError, match="image file not found"):
        scene.read_mask(0, 1)
    # a gray/ scene (ITODD style, .tif) reads as 3-channel RGB
    gdir = tmp_path / "test" / "000001"
    gray = rng.integers(0, 256, (12, 16), dtype=np.uint8)
    write_rgb(gdir / "gray" / "000005.tif", gray)
    gscene = BopScene(gdir)
    img = gscene.read_rgb(5)
    assert img.shape == (12, 16, 3)
    np.testing.assert_array_equal(img[..., 2], gray)


def test_instances_gt_info_mismatch_and_missing(tmp_path: Path) -> None:
    _make_dataset(tmp_path, n_scenes=1, n_images=2)
    sdir = tmp_path / "train_pbr" / "000001"
    info = json.loads((sdir / "scene_gt_info.json").read_text())
    info["1"] = info["1"][:1]
    (sdir / "scene_gt_info.json").write_text(json.dumps(info))
    split = BopDataset(tmp_path).split("train_pbr")
    assert len(list(split.instances())) == 4  # no visib filter: scene_gt_info is not needed
    with pytest.raises(BopFormatError, match=r"scene_gt_info.json: image 1: 1 entries but scene_gt.json has 2"):
        list(split.instances(min_visib_fract=0.1))
    (sdir / "scene_gt.json").unlink()
    with pytest.raises(BopFormatError, match=r"000001/scene_gt.json: file not found"):
        list(BopDataset(tmp_path).split("train_pbr").instances())
    with pytest.raises(BopFormatError, match="split folder not found"):
        BopDataset(tmp_path).split("test")


def test_old_writer_and_reader_names_warn_and_still_work(tmp_path: Path) -> None:
    import hccepose.bop as bop

    r = PoseResult(1, 2, 3, 0.5, np.eye(3), np.array([0.0, 0.0, 500.0]), 0.25)
    path = tmp_path / "m_ds-test.csv"
    with pytest.warns(DeprecationWarning, match="write_results_csv is deprecated.*save_results_csv"):
        bop.write_results_csv(path, [r])
    with pytest.warns(DeprecationWarning, match="use load_results_csv"):
        assert bop.read_results_csv(path) == bop.load_results_csv(path)
    gts = {0: [GTInstance(1, np.eye(3), [0.0, 0.0, 800.0])]}
    with pytest.warns(DeprecationWarning, match="save_scene_gt$"):
        bop.write_scene_gt(tmp_path / "scene_gt.json", gts)
    assert load_scene_gt(tmp_path / "scene_gt.json") == gts
    for old in ("write_scene_gt_coco", "write_camera_json", "write_scene_camera", "write_scene_gt_info"):
        assert getattr(bop, old).__name__ == old and getattr(bop, old).__wrapped__ is getattr(bop, "save" + old[5:])
