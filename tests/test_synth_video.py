"""synth --video: the frames of a camera moving smoothly around one scene, an occluder passing, GT per frame."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hccepose.bop import load_scene_camera, load_scene_gt
from hccepose.synth.generate import SynthConfig, generate_split
from hccepose.synth.video import PASS_FRAMES, pass_windows

N = 34


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    out = tmp_path_factory.mktemp("vid")
    cfg = SynthConfig(out=out, split="test", objects=("drill",), scenes=1, images_per_scene=N, targets_per_scene=(2, 2),
                      distractors=0, width=96, height=72, supersample=1, video=True, video_speed=2.0,
                      video_acceleration=0.1, video_occlusions=1, seed=2, progress=False)
    generate_split(cfg)
    return out / "test" / "000000"


def _centres(scene):
    cams = load_scene_camera(scene / "scene_camera.json")
    return np.array([-cams[k].R_w2c.T @ cams[k].t_w2c for k in range(N)])


def test_the_camera_turns_by_speed_plus_acceleration(video):
    c = _centres(video)
    gts = load_scene_gt(video / "scene_gt.json")
    cams = load_scene_camera(video / "scene_camera.json")
    # the look-at point: the targets' centre in the world, the same in every frame
    world = [np.mean([cams[k].R_w2c.T @ (g.t - cams[k].t_w2c) for g in gts[k]], axis=0) for k in range(N)]
    assert np.ptp(np.array(world), axis=0).max() < 1e-6
    rel = c - world[0]
    azim = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    steps = np.degrees(np.diff(azim))
    assert np.allclose(steps, 2.0 + 0.1 * (np.arange(N - 1) + 0.5), atol=1e-6)  # a0 + v k + a k^2 / 2
    assert np.allclose(np.linalg.norm(rel, axis=1), np.linalg.norm(rel[0]))  # at one distance


def test_every_frame_has_its_gt_and_the_pass_hides_a_target(video):
    gts = load_scene_gt(video / "scene_gt.json")
    info = json.loads((video / "scene_gt_info.json").read_text())
    assert sorted(gts) == list(range(N)) and all(len(g) == 2 for g in gts.values())
    visib = np.array([[g["visib_fract"] for g in info[str(k)]] for k in range(N)])
    (first, stop), = pass_windows(N, 1)
    assert stop - first == PASS_FRAMES
    assert np.all(visib[:first].max(axis=1) > 0.3) and np.all(visib[stop:].max(axis=1) > 0.3)
    assert visib[first:stop].min() == 0.0  # hidden whole for a few frames
    hidden = np.flatnonzero(visib.min(axis=1) == 0.0)
    assert first <= hidden.min() and hidden.max() < stop


def test_pass_windows_spread_over_the_video():
    assert pass_windows(100, 0) == []
    assert pass_windows(100, 2) == [(25, 41), (59, 75)]  # centres 33.3 and 66.7, 16 frames each
    assert pass_windows(10, 3) == [(2, 4), (4, 6), (6, 8)]  # a short video: 10 // 4 frames each
