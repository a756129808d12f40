"""inference.tracker: crops from the previous pose, the detector only when needed, identities, the gate, loss and
recovery, smoothing. A fake estimator stands in for the networks: it returns the true pose of the instance whose
projected centre lies in the crop box (with its projected box as the mask), so every number is known."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from hccepose.config import ConfigError
from hccepose.core.model_info import ModelInfo
from hccepose.core.se3filter import so3_exp
from hccepose.detect.boxes import BoxDetection
from hccepose.inference.poses import PoseEstimate
from hccepose.inference.tracker import Tracker, TrackSettings, box_iou

K = np.array([[500.0, 0.0, 160.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]])
W, H = 320, 240
INFO = ModelInfo(diameter=50.0, min_xyz=np.full(3, -20.0), size_xyz=np.full(3, 40.0))


@dataclass
class _Net:
    info: ModelInfo


@dataclass
class FakeEstimator:
    """Instances: per frame a list of (obj_id, R, t, visible); ``noise``: rotation/translation noise of the
    returned poses (rad, mm)."""

    frames: list[list[tuple[int, np.ndarray, np.ndarray, bool]]]
    noise: tuple[float, float] = (0.0, 0.0)
    fit: bool = False  # the pose's x off by 30 mm * (1 - IoU of crop and true box), confidence 0.9 * IoU
    frame: int = 0
    detect_calls: list[int] = field(default_factory=list)
    boxes_seen: list[list[BoxDetection]] = field(default_factory=list)
    priors_seen: list[list] = field(default_factory=list)

    def __post_init__(self):
        self.networks = {o: _Net(INFO) for o in {i[0] for f in self.frames for i in f}}
        self.rng = np.random.default_rng(0)

    @property
    def obj_ids(self):
        return sorted(self.networks)

    def _box(self, R, t):
        corners = INFO.min_xyz + np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)]) * INFO.size_xyz
        cam = corners @ R.T + t
        uv = cam[:, :2] / cam[:, 2:] * 500.0 + K[:2, 2]
        lo, hi = uv.min(0), uv.max(0)
        return (*lo, *(hi - lo))

    def detect(self, image):
        self.detect_calls.append(self.frame)
        return [BoxDetection(o, self._box(R, t), 0.9) for o, R, t, vis in self.frames[self.frame] if vis]

    def estimate(self, image, K_, detections, depth=None, priors=None):
        self.boxes_seen.append(list(detections))
        self.priors_seen.append(list(priors))
        out = []
        for det in detections:
            x, y, w, h = det.bbox
            best, dist = None, np.inf
            for o, R, t, vis in self.frames[self.frame]:
                u = t[:2] / t[2] * 500.0 + K[:2, 2]
                d = np.hypot(u[0] - x - w / 2, u[1] - y - h / 2)
                if o == det.obj_id and vis and x <= u[0] <= x + w and y <= u[1] <= y + h and d < dist:
                    best, dist = (R, t), d
            if best is None:  # nothing there: a pose the gate rejects
                out.append(_estimate(det, np.full((3, 3), np.nan), np.full(3, np.nan), False, 0.0, None))
                continue
            R, t = best
            R = so3_exp(self.rng.normal(0, self.noise[0], 3)) @ R
            t = t + self.rng.normal(0, self.noise[1], 3)
            fit = box_iou(det.bbox, self._box(*best)) if self.fit else 1.0
            t = t + np.array([30.0 * (1.0 - fit), 0.0, 0.0])
            mask = np.zeros((H, W), bool)
            bx, by, bw, bh = (int(round(v)) for v in self._box(*best))
            mask[max(by, 0):by + bh, max(bx, 0):bx + bw] = True
            out.append(_estimate(det, R, t, True, 0.9 * fit, mask))
        return out


def _estimate(det, R, t, success, conf, mask):
    empty = np.zeros((2, 2))
    return PoseEstimate(det.obj_id, R, t, det.score * conf, success, "", 0, conf, det, None, empty, empty, empty, empty,
                        mask)


def _rot(k):
    return so3_exp(np.array([0.01, 0.02, -0.01]) * k)


def _run(est, n, **settings):
    tracker = Tracker(est, K, TrackSettings(**settings))
    out = []
    for k in range(n):
        est.frame = k
        out.append(tracker.update(np.zeros((H, W, 3), np.uint8)))
    return tracker, out


def test_the_detector_runs_on_the_first_frame_only_and_crops_follow_the_pose():
    frames = [[(1, _rot(k), np.array([-40.0 + 4 * k, 10.0, 600.0]), True)] for k in range(12)]
    est = FakeEstimator(frames)
    tracker, out = _run(est, 12, redetect_every=0)
    assert est.detect_calls == [0]
    assert all(len(o) == 1 and o[0].track_id == 0 for o in out)
    for k, o in enumerate(out):
        assert np.allclose(o[0].t, frames[k][0][2]) and np.allclose(o[0].R, frames[k][0][1])
    assert all(b[0].source == "tracker" for b in est.boxes_seen[1:])
    # from the third frame the prior is the constant-velocity prediction: the frame's true pose
    for k in range(2, 12):
        R_p, t_p = est.priors_seen[k][0]
        assert np.allclose(t_p, frames[k][0][2], atol=1e-9) and np.allclose(R_p, frames[k][0][1], atol=1e-9)
    assert tracker.states()[0]["state"] == "tracked"
    est = FakeEstimator(frames)
    _, out = _run(est, 12)  # the default: also every redetect_every (5) frames; the kept track owns its box
    assert est.detect_calls == [0, 5, 10] and all(len(o) == 1 and o[0].track_id == 0 for o in out)


def test_on_a_detector_frame_a_track_keeps_the_more_confident_of_its_crop_and_the_detectors_box():
    frames = [[(1, _rot(k), np.array([-40.0 + 4 * k, 10.0, 600.0]), True)] for k in range(12)]
    est = FakeEstimator(frames, fit=True)  # the grown crop fits worse than the detector's tight box
    _, out = _run(est, 12)
    assert est.detect_calls == [0, 5, 10]
    assert [len(b) for b in est.boxes_seen] == [1, 1, 1, 1, 1, 2, 1, 1, 1, 1, 2, 1]  # both crops on 5 and 10
    assert all(len(o) == 1 and o[0].track_id == 0 for o in out)
    for k, o in enumerate(out):
        exact = k in (0, 5, 10)  # the detector's box: the better fit, its pose exact
        assert (o[0].detection.source == "detector") == exact, k
        assert np.allclose(o[0].t, frames[k][0][2]) == exact, k


def test_a_tracks_poses_keep_the_score_of_the_detector_box_it_came_from():
    frames = [[(1, _rot(k), np.array([-40.0 + 4 * k, 10.0, 600.0]), True)] for k in range(8)]
    est = FakeEstimator(frames)
    orig = est.detect
    est.detect = lambda image: [BoxDetection(d.obj_id, d.bbox, 0.4 if est.frame < 5 else 0.8) for d in orig(image)]
    _, out = _run(est, 8)  # the detector on frames 0 and 5; confidence 0.9
    assert [round(o[0].score, 6) for o in out] == [0.36] * 5 + [0.72] * 3


def test_an_instance_whose_first_pose_failed_is_found_by_the_periodic_detector():
    frames = [[(1, _rot(k), np.array([-40.0, 0.0, 600.0]), True), (1, _rot(k), np.array([40.0, 0.0, 600.0]), k >= 1)]
              for k in range(8)]
    est = FakeEstimator(frames)
    orig = est.detect
    # frame 0: the detector boxes the second instance too early (nothing there yet: its pose fails the gate)
    est.detect = lambda image: orig(image) + ([BoxDetection(1, (260.0, 95.0, 40.0, 40.0), 0.9)] if est.frame == 0
                                              else [])
    _, out = _run(est, 8, redetect_every=4)
    assert est.detect_calls == [0, 4]
    assert [len(o) for o in out] == [1, 1, 1, 1, 2, 2, 2, 2]


def test_a_lost_track_is_searched_for_search_frames_then_by_the_periodic_detector():
    # instance b leaves for good at frame 5 while a stays: lost after the misses of frames 5 and 6
    frames = [[(1, _rot(k), np.array([-40.0, 0.0, 600.0]), True), (1, _rot(k), np.array([40.0, 0.0, 600.0]), k < 5)]
              for k in range(24)]
    est = FakeEstimator(frames)
    tracker, _ = _run(est, 24, lost_after=2, search_frames=3, redetect_every=10)
    assert est.detect_calls == [0, 7, 8, 9, 10, 20]
    assert [s["state"] for s in tracker.states()] == ["tracked", "lost"]


def test_a_full_occlusion_is_lost_then_recovered_with_the_same_id():
    vis = [not 5 <= k <= 9 for k in range(16)]
    frames = [[(1, _rot(k), np.array([-30.0 + 3 * k, 0.0, 600.0]), vis[k])] for k in range(16)]
    est = FakeEstimator(frames)
    tracker, out = _run(est, 16, lost_after=2, redetect_every=0)
    assert [len(o) for o in out] == [1] * 5 + [0] * 5 + [1] * 6  # found again on the first visible frame
    assert {o[0].track_id for o in out if o} == {0}
    assert est.detect_calls == [0, 7, 8, 9, 10]  # lost after the misses of frames 5 and 6: the detector from 7 on
    est2 = FakeEstimator(frames)
    tracker2 = Tracker(est2, K, lost_after=2, redetect_every=0)
    states = []
    for k in range(7):
        est2.frame = k
        tracker2.update(np.zeros((H, W, 3), np.uint8))
        states.append(tracker2.states()[0]["state"])
    assert states == ["tracked"] * 5 + ["coasting", "lost"]


def test_a_re_found_track_takes_no_velocity_from_the_jump_while_it_was_lost():
    # hidden on frames 3-6 while it moves 60 mm (50 px) at once, then still: re-found on frame 7
    frames = [[(1, np.eye(3), np.array([-30.0 if k < 5 else 30.0, 0.0, 600.0]), not 3 <= k <= 6)] for k in range(10)]
    est = FakeEstimator(frames)
    _, out = _run(est, 10, lost_after=2, redetect_every=0, box_margin=0.0)
    assert [o[0].track_id for o in out if o] == [0] * 6
    side = est._box(np.eye(3), frames[9][0][2])[2]
    crop = est.boxes_seen[-2][0]  # frame 8's (frames 5 and 6 had no box): frame 7's box grown by box_margin only
    assert crop.source == "tracker" and crop.bbox[2] == pytest.approx(side, abs=1.0)


def test_two_instances_that_pass_each_other_keep_their_ids():
    frames = []
    for k in range(20):  # one moves right in front, the other left behind it: their boxes overlap mid-way
        a = (1, _rot(k), np.array([-60.0 + 6 * k, 0.0, 500.0]), True)
        b = (1, _rot(-k), np.array([60.0 - 6 * k, 8.0, 700.0]), True)
        frames.append([a, b])
    est = FakeEstimator(frames)
    tracker, out = _run(est, 20, duplicate_iou=0.95)
    first = {e.track_id: np.sign(e.t[0]) for e in out[0]}
    assert sorted(first) == [0, 1]
    for k, o in enumerate(out):
        assert len(o) == 2
        for e in o:
            gt = frames[k][0] if first[e.track_id] < 0 else frames[k][1]
            assert np.allclose(e.t, gt[2]), (k, e.track_id)


def test_a_track_that_slips_onto_another_instance_is_lost_and_keeps_its_id():
    frames = []
    for k in range(24):  # b passes behind a and is hidden there: its crop then finds a, a duplicate of a's track
        xb = 80.0 - 8.0 * k
        frames.append([(1, _rot(k), np.array([-10.0, 0.0, 500.0]), True),
                       (1, _rot(-k), np.array([xb, 6.0, 700.0]), not -25.0 <= xb <= 5.0)])
    est = FakeEstimator(frames)
    tracker, out = _run(est, 24)
    assert [len(o) for o in out] == [2] * 10 + [1] * 6 + [2] * 8
    assert tracker.states()[1]["state"] == "tracked" and tracker.track_count == 2  # b found again as track 1
    for k in range(16, 24):
        assert [e.track_id for e in out[k]] == [0, 1] and np.allclose(out[k][1].t, frames[k][1][2])
    assert est.detect_calls == [0, 5, 10, 11, 12, 13, 14, 15, 16, 20]  # searched for from the frame it was lost


def test_two_tracks_on_one_instance_become_one():
    frames = [[(1, _rot(k), np.array([0.0, 0.0, 600.0]), True)] for k in range(4)]
    est = FakeEstimator(frames)
    orig = est.detect
    est.detect = lambda image: orig(image) * 2  # the detector boxes the instance twice
    tracker, out = _run(est, 4)
    assert [len(o) for o in out] == [1, 1, 1, 1] and len(tracker.tracks) == 1


def test_smoothing_lowers_the_jitter():
    frames = [[(1, _rot(k), np.array([-50.0 + 2 * k, 0.0, 600.0]), True)] for k in range(60)]

    def jitter(smooth):
        est = FakeEstimator(frames, noise=(0.01, 3.0))
        _, out = _run(est, 60, smooth=smooth, smooth_translation=0.3, smooth_velocity=0.05)
        err = np.array([np.linalg.norm(o[0].t - frames[k][0][2]) for k, o in enumerate(out)])
        return np.abs(np.diff(err[10:])).mean()

    assert jitter(True) < 0.6 * jitter(False)


def test_bad_frames_and_cameras_are_clear_errors():
    frames = [[(1, np.eye(3), np.array([0.0, 0.0, 600.0]), True)]] * 2
    tracker = Tracker(FakeEstimator(frames), K)
    tracker.update(np.zeros((H, W, 3), np.uint8))
    with pytest.raises(ValueError, match="frame 1 is 160x120, the camera is 320x240"):
        tracker.update(np.zeros((120, 160, 3), np.uint8))
    with pytest.raises(ValueError, match="principal point"):
        Tracker(FakeEstimator(frames), K, image_size=(100, 100))
    with pytest.raises(ValueError, match="K"):
        Tracker(FakeEstimator(frames), np.eye(2))
    with pytest.raises(ConfigError, match="obj_ids"):
        Tracker(FakeEstimator(frames), K, obj_ids=(5,))
    with pytest.raises(ConfigError, match="lost_after"):
        TrackSettings(lost_after=0)


def test_the_estimator_hands_each_prior_to_its_crops_pnp(monkeypatch):
    """Estimator.estimate(priors=...): detection j's prior reaches the PnP of detection j (and no prior: None)."""
    from pathlib import Path

    from hccepose.inference import estimator as estimator_module
    from hccepose.inference.estimator import Estimator

    est = Estimator.from_checkpoints([Path(__file__).parent / "data" / "checkpoint_v1_lite.pt"])
    seen = []
    real = estimator_module.solve_pose

    def spy(*args, prior=None, **kwargs):
        seen.append(prior)
        return real(*args, prior=prior, **kwargs)

    monkeypatch.setattr(estimator_module, "solve_pose", spy)
    image = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    dets = [BoxDetection(1, (10.0, 10.0, 40.0, 40.0)), BoxDetection(1, (100.0, 60.0, 50.0, 40.0))]
    priors = [None, (np.eye(3), np.array([1.0, 2.0, 300.0]))]
    est.estimate(image, K, dets, priors=priors)
    assert seen[0] is None and seen[1][1].tolist() == [1.0, 2.0, 300.0]
    seen.clear()
    est.estimate(image, K, dets)
    assert seen == [None, None]
