"""report.track_video: the overlay's axes and box in known pixels, the mp4 writer, the page from tracks.jsonl."""

from __future__ import annotations

import json
from types import SimpleNamespace

import cv2
import numpy as np

from hccepose.core.model_info import ModelInfo
from hccepose.report.track_video import OverlayVideo, draw_track_overlay, read_tracks, track_colour, write_track_page

K = np.array([[400.0, 0.0, 100.0], [0.0, 400.0, 80.0], [0.0, 0.0, 1.0]])
INFO = ModelInfo(diameter=80.0, min_xyz=np.full(3, -20.0), size_xyz=np.full(3, 40.0))


def test_axes_box_and_colours_land_where_the_pose_projects():
    pose = SimpleNamespace(obj_id=1, R=np.eye(3), t=np.array([0.0, 0.0, 800.0]), track_id=1)
    image = draw_track_overlay(np.zeros((160, 200, 3), np.uint8), K, [pose], {1: INFO}, thickness=1)
    # axes half the diameter long: x ends at u = 100 + 400 * 40 / 800 = 120, y at v = 80 + 20 = 100
    assert tuple(image[80, 110]) == (255, 0, 0) and tuple(image[90, 100]) == (0, 255, 0)
    # the box's front face (z = -20 mm, 780 mm away) spans u = 100 +- 400 * 20 / 780
    edge = int(round(100 + 400 * 20 / 780))
    assert tuple(image[80 + 5, edge]) == track_colour(1) or tuple(image[80 + 5, edge - 1]) == track_colour(1)
    behind = SimpleNamespace(obj_id=1, R=np.eye(3), t=np.array([0.0, 0.0, -50.0]), track_id=0)
    assert not draw_track_overlay(np.zeros((160, 200, 3), np.uint8), K, [behind], {1: INFO}).any()


def test_the_video_has_every_frame(tmp_path):
    video = OverlayVideo(tmp_path / "v.mp4", 12)
    for k in range(5):
        video.write(np.full((31, 41, 3), 40 * k, np.uint8))  # odd sides: padded to even
    video.close()
    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 5 and int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == 42
    cap.release()


def test_the_page_plots_each_track(tmp_path):
    lines = []
    for k in range(6):
        R = cv2.Rodrigues(np.array([0.0, 0.0, 0.1 * k]))[0]
        tracks = [{"track_id": 3, "obj_id": 1, "state": "tracked", "R": R.reshape(-1).tolist(), "t": [k, 0, 500]}]
        if k == 2:
            tracks[0]["state"] = "coasting"
        lines.append(json.dumps({"frame": k, "tracks": tracks}))
    lines.insert(3, json.dumps({"frame": 99, "skipped": "unreadable"}))
    (tmp_path / "tracks.jsonl").write_text("\n".join(lines) + "\n")
    series = read_tracks(tmp_path / "tracks.jsonl")
    assert series[3]["frame"] == [0, 1, 3, 4, 5]
    assert np.allclose(np.array(series[3]["rotvec"])[:, 2], np.degrees([0.0, 0.1, 0.3, 0.4, 0.5]))
    page = write_track_page(tmp_path, tmp_path / "tracks.jsonl", {"frames": 6}, "overlay.mp4").read_text()
    assert "track 3 (object 1, 5 frames)" in page and (tmp_path / "figures" / "track_3.png").is_file()
