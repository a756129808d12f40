"""hccepose track end to end on tiny inputs (the lite checkpoint, an untrained detector: the plumbing, the files,
and every bad input the issue names)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from hccepose.bop.results import load_results_csv
from hccepose.cli import main

CKPT = Path(__file__).parent / "data" / "checkpoint_v1_lite.pt"  # obj 1, lite, 32 -> 16 px
W, H = 160, 120


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    import torch

    from hccepose.detect.checkpoint import save_detector_checkpoint
    from hccepose.detect.network import build_detector, preset_config

    root = tmp_path_factory.mktemp("track")
    torch.manual_seed(0)
    cfg = preset_config("cpu", [1])
    (root / "det").mkdir()
    save_detector_checkpoint(root / "det" / "detector.pt", build_detector(cfg), cfg, step=0)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for _ in range(5)]
    (root / "frames").mkdir()
    for k, f in enumerate(frames):
        cv2.imwrite(str(root / "frames" / f"{k:04d}.png"), f)
    (root / "frames" / "0002.png").write_bytes(b"\x89PNG broken")  # a corrupt frame in the middle
    (root / "cam.json").write_text(json.dumps({"cam_K": [150, 0, 80, 0, 150, 60, 0, 0, 1], "width": W,
                                               "height": H}))
    return root


def _track(inputs, out, *extra):
    return main(["track", "--camera", str(inputs / "cam.json"), "--checkpoints", str(CKPT), "--detector",
                 str(inputs / "det"), "--out", str(out), "--min-score", "0", "--keep-confidence", "0",
                 "--min-confidence", "0", *extra])


def test_frames_folder_to_csv_jsonl_video_and_page(inputs, tmp_path, capsys):
    assert _track(inputs, tmp_path / "out", "--frames", str(inputs / "frames")) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] == 5 and summary["skipped"] == 1
    lines = [json.loads(x) for x in (tmp_path / "out" / "tracks.jsonl").read_text().splitlines()]
    assert [x["frame"] for x in lines] == [0, 1, 2, 3, 4]
    assert "not a readable image" in lines[2]["skipped"]
    assert lines[0]["detector"] is True and "total" in lines[0]["ms"]
    rows = load_results_csv(tmp_path / "out" / "hccepose-track_video-test.csv")
    assert len(rows) == summary["poses"] and {r.im_id for r in rows} <= {0, 1, 3, 4}
    cap = cv2.VideoCapture(str(tmp_path / "out" / "overlay.mp4"))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 4  # the four decoded frames
    assert (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))) == (W, H)
    cap.release()
    assert "hccepose track" in (tmp_path / "out" / "report.html").read_text()


def test_a_video_file_is_tracked(inputs, tmp_path):
    from hccepose.report.track_video import OverlayVideo

    video = OverlayVideo(tmp_path / "in.mp4", 10)
    for k in range(4):
        video.write(cv2.imread(str(inputs / "frames" / f"{k if k != 2 else 1:04d}.png"))[..., ::-1])
    video.close()
    assert _track(inputs, tmp_path / "out", "--video", str(tmp_path / "in.mp4"), "--no-overlay") == 0
    assert len((tmp_path / "out" / "tracks.jsonl").read_text().splitlines()) == 4
    assert not (tmp_path / "out" / "overlay.mp4").exists()


def test_a_frame_of_another_size_stops_with_the_csv_so_far(inputs, tmp_path, capsys):
    frames = tmp_path / "frames"
    frames.mkdir()
    for k in range(3):
        cv2.imwrite(str(frames / f"{k}.png"), cv2.imread(str(inputs / "frames" / "0000.png")))
    cv2.imwrite(str(frames / "3.png"), np.zeros((60, 80, 3), np.uint8))
    assert _track(inputs, tmp_path / "out", "--frames", str(frames)) == 2
    err = capsys.readouterr().err
    assert "frame 3 is 80x60, the camera is 160x120" in err
    rows = load_results_csv(tmp_path / "out" / "hccepose-track_video-test.csv")
    assert {r.im_id for r in rows} <= {0, 1, 2}
    assert len((tmp_path / "out" / "tracks.jsonl").read_text().splitlines()) == 3


@pytest.mark.parametrize(("source", "message"), [
    (["--video", "VIDEO"], "--video: VIDEO: not a video OpenCV can open"),
    (["--video", "MISSING"], "--video: no such file"),
    (["--camera-index", "57"], "--camera-index: no camera with index 57"),
    (["--frames", "EMPTY"], "--frames: EMPTY holds no image files"),
])
def test_sources_that_cannot_be_opened(inputs, tmp_path, capsys, source, message):
    (tmp_path / "bad.mp4").write_bytes(b"this is no video" * 10)
    (tmp_path / "empty").mkdir()
    names = {"VIDEO": str(tmp_path / "bad.mp4"), "MISSING": str(tmp_path / "none.mp4"),
             "EMPTY": str(tmp_path / "empty")}
    source = [names.get(s, s) for s in source]
    assert _track(inputs, tmp_path / "out", *source) == 2
    err = capsys.readouterr().err
    for key, value in names.items():
        message = message.replace(key, value)
    assert message in err, err


@pytest.mark.parametrize("content", [[[1, 0, 0], [0, 1, 0]], {"cam_K": [1, 2, 3, 4]}, {"width": 3}, "nan"])
def test_a_camera_file_of_the_wrong_shape(inputs, tmp_path, capsys, content):
    cam = tmp_path / "cam.json"
    cam.write_text(content if isinstance(content, str) else json.dumps(content))
    code = main(["track", "--camera", str(cam), "--checkpoints", str(CKPT), "--detector", str(inputs / "det"),
                 "--out", str(tmp_path / "out"), "--frames", str(inputs / "frames")])
    assert code == 2
    assert "--camera: " in capsys.readouterr().err


def test_two_sources_are_refused(inputs, tmp_path, capsys):
    assert _track(inputs, tmp_path / "out", "--frames", str(inputs / "frames"), "--camera-index", "0") == 2
    assert "exactly one frame source" in capsys.readouterr().err
