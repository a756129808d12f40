"""The Tracker: a pose for every frame of a camera stream, one track (and id) per object instance.

``Tracker(estimator, K).update(frame[, depth]) -> list[PoseEstimate]`` (each with its ``track_id``). Per frame:

1. Every kept track predicts its pose (:class:`hccepose.core.se3filter.PoseFilter`: the last pose moved by the
   velocity of the frames before) and moves its last box (the predicted mask's) with the projected object centre
   to it; that box, grown by ``box_margin`` of its size and by ``motion_margin`` times the box centre's motion
   since the frame before, is the crop's box: the detector is skipped.
2. The detector runs on the first frame, while an object has no kept track, for ``search_frames`` frames after
   a track is lost, and every ``redetect_every`` frames (an instance the detector saw while its pose failed
   gets another chance, a lost one that came back is found). A box that overlaps a kept track's crop (IoU >
   ``_OWNED_IOU``; one box per track, the best overlap) is that track's second crop; the other boxes re-find
   lost tracks of their object (nearest box centre first, one each) or start new ones (up to
   ``max_instances`` tracks per object, lost ones included).
3. One :meth:`Estimator.estimate` call for all boxes, each PnP seeded with its track's predicted pose
   (``priors``; with depth, the ICP starts from it when the PnP finds none). Of a track's two crops the pose
   that passes the gate with the higher confidence is the track's (a crop drifted off the instance is
   corrected by the detector's box).
4. The confidence gate: a pose that succeeded (PnP confidence >= the estimator's ``min_confidence``) with
   confidence >= ``keep_confidence`` (default 0: success alone) keeps its track
   ("tracked"); otherwise the track coasts on its prediction ("coasting", no pose returned) and after
   ``lost_after`` such frames in a row is "lost" (kept for re-identification by the detector). Two kept
   tracks of one object whose boxes overlap by more than ``duplicate_iou`` are one instance: a track begun
   this frame gives way to an older one, else the less confident one does. The one that gives way is
   dropped if it began this frame, else it goes back to where it was before this frame and is lost (two
   instances that pass each other keep their ids: the detector re-finds the hidden one there).
5. With ``smooth`` the returned pose is the filter's (gains ``smooth_rotation``, ``smooth_translation``,
   ``smooth_velocity``), else the measured one (the filter still predicts the next crop). Its ``score`` is, as
   the per-frame estimator's, a detector score times the PnP confidence: the score of the detector box the
   track's pose last came from (a track begun on a weak box stays ranked low in a BOP CSV).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from hccepose.config import ConfigError, setting, validate
from hccepose.core.camera import check_intrinsics
from hccepose.core.geometry import mask_box
from hccepose.core.se3filter import PoseFilter
from hccepose.detect.boxes import BoxDetection
from hccepose.inference.estimator import Estimator
from hccepose.inference.poses import PoseEstimate, check_image

#: a track's states (``Track.state``, tracks.jsonl)
TRACK_STATES = ("tracked", "coasting", "lost")

#: a detection box overlapping a kept track's box by more than this IoU belongs to that track
_OWNED_IOU = 0.3
#: a box narrower or lower than this (pixels, inside the image) gives no crop
_MIN_BOX_PX = 4.0
#: the Track fields a duplicate's track gets back (Tracker._deduplicate)
_STATE_FIELDS = ("R", "t", "box", "confidence", "last_frame", "motion_px", "state", "misses", "lost_frame",
                 "detector_score")


@dataclass(frozen=True)
class TrackSettings:
    """How the Tracker follows objects from frame to frame (the module docstring's steps)."""

    obj_ids: tuple[int, ...] | None = setting(None, help="objects to track (default: every object the "
                                                         "estimator has a network for)", min=1)
    max_instances: int = setting(8, help="tracks per object (instances followed at once, lost ones included)", min=1)
    min_score: float = setting(0.1, help="detector boxes below this score start or re-find no track", min=0, max=1)
    keep_confidence: float = setting(0.0, help="a pose whose PnP confidence is below this is a miss (besides "
                                              "the PnP's own min_confidence: a pose must succeed)", min=0, max=1)
    lost_after: int = setting(2, help="misses in a row after which a track is lost (the detector looks for it)",
                              min=1)
    box_margin: float = setting(0.0, help="the predicted box grown by this share of its size on each side (0: the "
                                          "crop as tight as the training crops' boxes)", min=0)
    motion_margin: float = setting(1.0, help="... and by this many times its centre's motion since the frame "
                                             "before", min=0)
    redetect_every: int = setting(5, help="run the detector every this many frames even when every track is kept "
                                          "(0: only for lost tracks and untracked objects)", min=0)
    search_frames: int = setting(30, help="frames after a track is lost during which the detector runs on every "
                                          "frame to re-find it (later only every redetect_every frames)", min=0)
    duplicate_iou: float = setting(0.6, help="two tracks of one object whose boxes overlap more are one instance",
                                   above=0, max=1)
    smooth: bool = setting(False, help="return each track's filtered pose (a constant-velocity filter on SE(3))")
    smooth_rotation: float = setting(0.5, help="the filter's rotation gain (1: the measurement)", above=0, max=1)
    smooth_translation: float = setting(0.5, help="the filter's translation gain (1: the measurement)", above=0,
                                        max=1)
    smooth_velocity: float = setting(0.2, help="the filter's velocity gain", min=0, max=1)

    def __post_init__(self) -> None:
        validate(self)
        if self.obj_ids is not None and not self.obj_ids:
            raise ConfigError("must list at least one id", field="obj_ids")


@dataclass(eq=False)
class Track:
    """One followed instance: its id, object, state, last pose (R, t mm), box [x, y, w, h] (pixels) and filter."""

    track_id: int
    obj_id: int
    filter: PoseFilter
    state: str = "tracked"
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    confidence: float = 0.0
    box: tuple[float, float, float, float] | None = None
    last_frame: int = -1
    misses: int = 0
    motion_px: float = 0.0
    lost_frame: int = -1
    detector_score: float = 1.0  # the score of the last detector box its pose came from
    before: tuple | None = None  # _STATE_FIELDS before this frame's update (None: the track began this frame)

    def record(self) -> dict[str, Any]:
        """The track's state as JSON types (one entry of tracks.jsonl)."""
        pose = self.R is not None and self.state != "lost"
        return {"track_id": self.track_id, "obj_id": self.obj_id, "state": self.state,
                "confidence": round(float(self.confidence), 4), "misses": self.misses,
                "box": None if self.box is None else [round(float(v), 1) for v in self.box],
                "R": np.asarray(self.R).reshape(-1).round(6).tolist() if pose else None,
                "t": np.asarray(self.t).round(3).tolist() if pose else None}


@dataclass(eq=False)
class _Job:
    """One box of this frame's estimate call: the track it updates (None: a new track) and its prior."""

    detection: BoxDetection
    track: Track | None
    prior: tuple[np.ndarray, np.ndarray] | None = None
    timings: dict[str, float] = field(default_factory=dict)


class Tracker:
    """Poses for consecutive frames of one camera (see the module docstring)."""

    def __init__(self, estimator: Estimator, K: np.ndarray, settings: TrackSettings | None = None,
                 image_size: tuple[int, int] | None = None, **overrides: Any):
        """``K`` (3, 3) of the frames; ``image_size`` (width, height) when known (else the first frame's): a
        frame of another size raises ValueError, as does a principal point outside the frame. ``overrides``:
        TrackSettings fields over ``settings``."""
        self.estimator = estimator
        self.K = check_intrinsics(K)
        base = settings if settings is not None else TrackSettings()
        self.settings = dataclasses.replace(base, **overrides) if overrides else base
        ids = self.settings.obj_ids if self.settings.obj_ids is not None else estimator.obj_ids
        unknown = sorted(set(ids) - set(estimator.obj_ids))
        if unknown:
            raise ConfigError(f"objects {unknown} have no pose network (the estimator has {estimator.obj_ids})",
                              field="obj_ids")
        self.obj_ids = sorted(int(i) for i in ids)
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        if self.image_size is not None:
            self._check_size(self.image_size)
        self.tracks: list[Track] = []
        self.frame_index = -1
        self.detector_ran = False
        self.timings_ms: dict[str, float] = {}
        self._next_id = 0

    @property
    def track_count(self) -> int:
        """Track ids issued so far (instances ever tracked)."""
        return self._next_id

    def _check_size(self, size: tuple[int, int]) -> None:
        width, height = size
        cx, cy = self.K[0, 2], self.K[1, 2]
        if not (0.0 < cx < width and 0.0 < cy < height):
            raise ValueError(f"the camera's principal point ({cx:g}, {cy:g}) lies outside a {width}x{height} frame: "
                             f"the camera matrix is for another image size")

    def _frame(self, frame: np.ndarray) -> np.ndarray:
        frame = check_image(frame)
        size = (frame.shape[1], frame.shape[0])
        if self.image_size is None:
            self._check_size(size)
            self.image_size = size
        elif size != self.image_size:
            raise ValueError(f"frame {self.frame_index + 1} is {size[0]}x{size[1]}, the camera is "
                             f"{self.image_size[0]}x{self.image_size[1]}")
        return frame

    def reset(self) -> None:
        """Forget every track (the next frame runs the detector); track ids keep counting."""
        self.tracks = []
        self.frame_index = -1

    def update(self, frame: np.ndarray, depth: np.ndarray | None = None) -> list[PoseEstimate]:
        """The poses of the kept tracks in ``frame`` (RGB uint8 (H, W, 3)), by track id; ``depth`` (H, W) mm
        for the RGB-D path. ``timings_ms`` then holds this frame's detect / estimate / total milliseconds."""
        t0 = time.perf_counter()
        frame = self._frame(frame)
        self.frame_index += 1
        jobs = [job for tr in self.tracks if tr.state != "lost" for job in [self._track_job(tr)] if job is not None]
        t1 = time.perf_counter()
        self.detector_ran = self._needs_detector()
        if self.detector_ran:
            jobs += self._detector_jobs(frame, jobs)
        t2 = time.perf_counter()
        estimates = self.estimator.estimate(frame, self.K, [j.detection for j in jobs], depth=depth,
                                            priors=[j.prior for j in jobs]) if jobs else []
        t3 = time.perf_counter()
        kept = [self._gate(job, est) for job, est in self._best_crops(jobs, estimates)]
        out = self._deduplicate([e for e in kept if e is not None])
        for tr in self.tracks:
            if tr.state != "lost" and tr.last_frame < self.frame_index and not any(j.track is tr for j in jobs):
                self._miss(tr)  # no crop this frame (its box left the image)
        self.timings_ms = {"predict": (t1 - t0) * 1e3, "detect": (t2 - t1) * 1e3 if self.detector_ran else 0.0,
                           "estimate": (t3 - t2) * 1e3, "total": (time.perf_counter() - t0) * 1e3}
        return sorted(out, key=lambda e: e.track_id)

    def _needs_detector(self) -> bool:
        s = self.settings
        if self.frame_index == 0 or (s.redetect_every and self.frame_index % s.redetect_every == 0):
            return True
        kept = {tr.obj_id for tr in self.tracks if tr.state != "lost"}
        searching = any(tr.state == "lost" and self.frame_index - tr.lost_frame <= s.search_frames
                        for tr in self.tracks)
        return searching or any(o not in kept for o in self.obj_ids)

    def _track_job(self, tr: Track) -> _Job | None:
        """The crop box of a kept track: its last box (the predicted mask's) moved with the projected object
        centre from its last pose to the predicted one and scaled by the depth ratio (None when behind the
        camera or out of the image)."""
        gap = self.frame_index - tr.last_frame
        R, t = tr.filter.predict(gap)
        info = self.estimator.networks[tr.obj_id].info
        centre = info.min_xyz + info.size_xyz / 2
        c0, c1 = tr.R @ centre + tr.t, R @ centre + t
        if not (np.all(np.isfinite(c1)) and c0[2] > 1e-3 and c1[2] > 1e-3) or tr.box is None:
            return None
        u0, u1 = self.K[:2, :2] @ (c0[:2] / c0[2]) + self.K[:2, 2], self.K[:2, :2] @ (c1[:2] / c1[2]) + self.K[:2, 2]
        scale = c0[2] / c1[2]
        x, y, w, h = tr.box
        cx, cy = x + w / 2 + u1[0] - u0[0], y + h / 2 + u1[1] - u0[1]
        box = (cx - scale * w / 2, cy - scale * h / 2, scale * w, scale * h)
        s = self.settings
        dx = s.box_margin * box[2] + s.motion_margin * tr.motion_px * gap
        dy = s.box_margin * box[3] + s.motion_margin * tr.motion_px * gap
        grown = self._clip((box[0] - dx, box[1] - dy, box[2] + 2 * dx, box[3] + 2 * dy))
        if grown is None:
            return None
        return _Job(BoxDetection(tr.obj_id, grown, tr.detector_score, "tracker"), tr, (R, t))

    def project_box(self, obj_id: int, R: np.ndarray, t: np.ndarray) -> tuple[float, float, float, float] | None:
        """The image box [x, y, w, h] of the object's models_info box at pose (R, t), None behind the camera."""
        info = self.estimator.networks[obj_id].info
        bits = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)], dtype=np.float64)
        corners = info.min_xyz + bits * info.size_xyz
        cam = corners @ np.asarray(R).T + np.asarray(t)
        if not np.all(np.isfinite(cam)) or np.any(cam[:, 2] <= 1e-3):
            return None
        uv = cam[:, :2] / cam[:, 2:] * np.diag(self.K)[:2] + self.K[:2, 2]
        lo, hi = uv.min(0), uv.max(0)
        return float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1])

    def _clip(self, box) -> tuple[float, float, float, float] | None:
        """``box`` cut to the image (None when less than ``_MIN_BOX_PX`` of it is inside)."""
        width, height = self.image_size
        x0, y0 = max(box[0], 0.0), max(box[1], 0.0)
        x1, y1 = min(box[0] + box[2], width - 1.0), min(box[1] + box[3], height - 1.0)
        if x1 - x0 < _MIN_BOX_PX or y1 - y0 < _MIN_BOX_PX:
            return None
        return x0, y0, x1 - x0, y1 - y0

    def _detector_jobs(self, frame: np.ndarray, tracked: list[_Job]) -> list[_Job]:
        """The detector's boxes as jobs: a kept track's second crop, lost tracks re-found, then new tracks."""
        s = self.settings
        dets = [d for d in self.estimator.detect(frame) if d.obj_id in self.obj_ids and d.score >= s.min_score]
        jobs = []
        for obj_id in self.obj_ids:
            mine = sorted((d for d in dets if d.obj_id == obj_id), key=lambda d: -d.score)
            own = [j for j in tracked if j.detection.obj_id == obj_id]
            if mine and own:  # a kept track's box: its second crop; the other boxes on kept tracks: dropped
                iou = np.array([[box_iou(j.detection.bbox, d.bbox) for d in mine] for j in own])
                for r, c in zip(*linear_sum_assignment(-iou)):
                    if iou[r, c] > _OWNED_IOU:
                        jobs.append(_Job(mine[c], own[r].track, own[r].prior))
                mine = [d for c, d in enumerate(mine) if not np.any(iou[:, c] > _OWNED_IOU)]
            lost = [tr for tr in self.tracks if tr.obj_id == obj_id and tr.state == "lost"]
            taken: set[int] = set()
            if mine and lost:
                cost = np.array([[_centre_distance(tr.box, d.bbox) for d in mine] for tr in lost])
                for r, c in zip(*linear_sum_assignment(cost)):
                    jobs.append(_Job(mine[c], lost[r], (lost[r].R, lost[r].t)))
                    taken.add(c)
            room = s.max_instances - sum(tr.obj_id == obj_id for tr in self.tracks)
            for c, d in enumerate(mine):
                if c not in taken and room > 0:
                    jobs.append(_Job(d, None))
                    room -= 1
        return jobs

    def _passes(self, est: PoseEstimate) -> bool:
        return bool(est.has_pose and est.success and est.confidence >= self.settings.keep_confidence)

    def _best_crops(self, jobs: list[_Job], estimates: list[PoseEstimate]) -> list[tuple[_Job, PoseEstimate]]:
        """One (job, estimate) per track: of a kept track's own crop and the detector's box, the pose that passes
        the gate with the higher confidence (the detector's on a tie); new-track jobs as they are."""
        best: dict[Track, tuple[_Job, PoseEstimate]] = {}
        out: list[tuple[_Job, PoseEstimate]] = []
        for job, est in zip(jobs, estimates):
            if job.track is None:
                out.append((job, est))
                continue
            if job.track in best:
                other = best[job.track][1]
                if (self._passes(est), est.confidence) < (self._passes(other), other.confidence):
                    continue
            best[job.track] = (job, est)
        return list(best.values()) + out

    def _gate(self, job: _Job, est: PoseEstimate) -> PoseEstimate | None:
        """Keep or miss the job's track with this estimate (a new track only when it passes)."""
        tr = job.track
        if not self._passes(est):
            if tr is not None and tr.state != "lost":
                self._miss(tr)
            return None
        created = tr is None
        if created:
            tr = Track(self._next_id, est.obj_id, self._new_filter())
            self._next_id += 1
            self.tracks.append(tr)
        was_lost = tr.state == "lost"
        if was_lost:
            tr.filter = self._new_filter()  # the velocity before the loss is stale
        gap = max(self.frame_index - tr.last_frame, 1) if tr.filter.updates else 1
        R_f, t_f = tr.filter.update(est.R, est.t, gap)
        if self.settings.smooth:
            est.R, est.t = R_f, t_f
        old = tr.box
        tr.before = None if created else tuple(getattr(tr, name) for name in _STATE_FIELDS)
        tr.R, tr.t, tr.confidence, tr.state, tr.misses, tr.last_frame = est.R, est.t, est.confidence, "tracked", 0, \
            self.frame_index
        tr.box = _mask_box(est) or self.project_box(tr.obj_id, est.R, est.t) or est.detection.bbox
        if est.detection.source != "tracker":
            tr.detector_score = est.detection.score
        if old is not None and not created and not was_lost:  # the motion of a re-found track is not a velocity
            tr.motion_px = _centre_distance(old, tr.box) / gap
        est.track_id = tr.track_id
        return est

    def _miss(self, tr: Track) -> None:
        tr.misses += 1
        tr.state = "lost" if tr.misses >= self.settings.lost_after else "coasting"
        if tr.state == "lost":
            tr.motion_px, tr.lost_frame = 0.0, self.frame_index

    def _deduplicate(self, estimates: list[PoseEstimate]) -> list[PoseEstimate]:
        """Of two kept tracks of one object on one place (their boxes' IoU above ``duplicate_iou``) one returns
        no pose: a track begun this frame before an older one, else the less confident. A track that existed
        before this frame goes back to its state before it, lost (its id kept for the detector to re-find it);
        a track begun this frame is removed."""
        by_id = {tr.track_id: tr for tr in self.tracks}
        dropped: set[int] = set()
        # the older track keeps the instance (its id stays), then the more confident
        ranked = sorted(estimates, key=lambda e: (by_id[e.track_id].before is None, -e.confidence))
        for i, a in enumerate(ranked):
            for b in ranked[i + 1:]:
                if a.obj_id == b.obj_id and a.track_id not in dropped and b.track_id not in dropped and \
                        box_iou(by_id[a.track_id].box, by_id[b.track_id].box) > self.settings.duplicate_iou:
                    dropped.add(b.track_id)
        for tid in dropped:
            tr = by_id[tid]
            if tr.before is not None:
                was_lost = tr.before[_STATE_FIELDS.index("state")] == "lost"
                for name, value in zip(_STATE_FIELDS, tr.before):
                    setattr(tr, name, value)
                if not was_lost:
                    tr.misses, tr.state, tr.lost_frame = self.settings.lost_after, "lost", self.frame_index
        self.tracks = [tr for tr in self.tracks if tr.track_id not in dropped or tr.before is not None]
        return [e for e in estimates if e.track_id not in dropped]

    def _new_filter(self) -> PoseFilter:
        s = self.settings
        if not s.smooth:
            return PoseFilter()
        return PoseFilter(s.smooth_rotation, s.smooth_velocity, s.smooth_translation, s.smooth_velocity)

    def states(self) -> list[dict[str, Any]]:
        """Every track's :meth:`Track.record` (lost ones too), by id."""
        return [tr.record() for tr in sorted(self.tracks, key=lambda tr: tr.track_id)]


def _mask_box(est: PoseEstimate) -> tuple[float, float, float, float] | None:
    """The box of the estimate's predicted mask (image pixels), None without one."""
    if est.mask is None or not est.mask.any():
        return None
    x, y, w, h = mask_box(est.mask)
    return float(x), float(y), float(w + 1), float(h + 1)


def box_iou(a, b) -> float:
    """Intersection over union of two [x, y, w, h] boxes (0 when either is None)."""
    if a is None or b is None:
        return 0.0
    w = min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0])
    h = min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1])
    inter = max(w, 0.0) * max(h, 0.0)
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def _centre_distance(a, b) -> float:
    """Distance (pixels) between the centres of two [x, y, w, h] boxes (a None box: far)."""
    if a is None or b is None:
        return 1e9
    return float(np.hypot(a[0] + a[2] / 2 - b[0] - b[2] / 2, a[1] + a[3] / 2 - b[1] - b[3] / 2))
