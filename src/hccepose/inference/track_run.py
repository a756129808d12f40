"""One tracking run over a video, a folder of frames or a camera (:class:`TrackConfig`, :func:`run_track`): the
Tracker on every frame, a BOP results CSV (``im_id`` = frame index) and ``tracks.jsonl`` (per frame: the tracks'
ids, states, confidences and poses, the per-stage milliseconds).

A frame that cannot be decoded is logged, recorded in tracks.jsonl (``skipped``) and left out; an error that
stops the run (a frame of another size than the camera's, Ctrl-C) keeps the CSV and the jsonl of the frames done
so far. ``on_frame(frame, estimates, tracker)`` is called after each frame (the overlay video of ``hccepose
track`` is drawn there).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from tqdm import tqdm

from hccepose.bop.results import PoseResult, results_filename, save_results_csv
from hccepose.config import ConfigError, from_dict, setting, validate
from hccepose.core.io import claim_output_folder, note_written
from hccepose.inference.estimator import Estimator
from hccepose.inference.frames import Frame, camera_frames, folder_frames, load_camera_file, video_frames
from hccepose.inference.poses import PoseEstimate
from hccepose.inference.runtime import RUNTIMES
from hccepose.inference.settings import InferenceSettings, is_setting
from hccepose.inference.tracker import Tracker, TrackSettings

log = logging.getLogger(__name__)

#: the command name in the output folder's marker
MADE_BY = "hccepose track"
#: the results CSV's name parts (BOP: METHOD_DATASET-SPLIT.csv)
METHOD, DATASET, SPLIT = "hccepose-track", "video", "test"
TRACKS_FILE = "tracks.jsonl"


@dataclass(frozen=True)
class TrackConfig:
    """One tracking run: exactly one frame source (``video``, ``frames``, ``camera_index``), the camera matrix
    file, the networks, the detector (the first frame's boxes and lost tracks'), the output folder, and the
    Estimator's and the Tracker's settings as sections."""

    camera: str = setting(help="camera matrix JSON (a BOP camera.json, {\"cam_K\": 9 numbers}, or a 3 x 3 list)")
    checkpoints: tuple[str, ...] = setting(help="pose checkpoints (files, run folders, or .onnx exports)")
    detector: str = setting(help="detector run folder (RUN/detector.pt), its file or its .onnx export")
    out: str = setting(help="output folder")
    video: str | None = setting(None, help="a video file")
    frames: str | None = setting(None, help="a folder of frame images (name order)")
    camera_index: int | None = setting(None, help="a camera, by OpenCV's index (0: the first)", min=0)
    models: str | None = setting(None, help="a BOP models/ folder: the overlay draws each model's outline (without "
                                            "it, its models_info box)")
    overlay: bool = setting(True, help="write the overlay video (overlay.mp4) and the report page")
    video_fps: float | None = setting(None, help="frame rate of the overlay video (default: the source's, else 30)",
                                      above=0)
    max_frames: int | None = setting(None, help="stop after this many frames (default: the source's end)", min=1)
    scene_id: int = setting(0, help="scene_id of the results CSV's rows", min=0)
    device: str = setting("cpu", help="cpu or cuda")
    runtime: str = setting("torch", help="what runs the pose networks: torch or onnxruntime", choices=RUNTIMES)
    inference: InferenceSettings = setting(default_factory=InferenceSettings, help="the Estimator's settings")
    track: TrackSettings = setting(default_factory=TrackSettings, help="the Tracker's settings")
    progress: bool = setting(True, help="show a progress bar with the frame rate", flag=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "checkpoints", tuple(os.fspath(c) for c in self.checkpoints))
        validate(self)
        sources = [name for name in ("video", "frames", "camera_index") if getattr(self, name) is not None]
        if len(sources) != 1:
            raise ConfigError(f"give exactly one frame source: video, frames or camera_index (got "
                              f"{sources or 'none'})", field=sources[-1] if sources else "video")
        if not self.checkpoints:
            raise ConfigError("give at least one pose checkpoint", field="checkpoints")

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "track settings") -> TrackConfig:
        """From a mapping of leaf names (the inference and track settings' too, flat) or with ``inference`` /
        ``track`` sections; ConfigError naming an unknown key or a bad value."""
        data = dict(data)
        inference = {**(data.pop("inference", None) or {}), **{k: data.pop(k) for k in list(data) if is_setting(k)}}
        track_names = {f.name for f in dataclasses.fields(TrackSettings)}
        track = {**(data.pop("track", None) or {}), **{k: data.pop(k) for k in list(data) if k in track_names}}
        cfg = from_dict(cls, data, source)
        if inference:
            cfg = dataclasses.replace(cfg, inference=InferenceSettings.from_dict(inference, source))
        if track:
            cfg = dataclasses.replace(cfg, track=from_dict(TrackSettings, track, source))
        return cfg


@dataclass
class TrackSummary:
    """What a run did: frames read / tracked / skipped, the median and mean frame rate, the files written."""

    frames: int
    skipped: int
    poses: int
    tracks: int
    fps: float
    median_ms: float
    results_csv: str
    tracks_jsonl: str


def open_source(cfg: TrackConfig) -> Iterator[Frame]:
    """The frames of the configured source (its errors name its setting)."""
    if cfg.video is not None:
        return video_frames(cfg.video)
    if cfg.frames is not None:
        return folder_frames(cfg.frames)
    return camera_frames(int(cfg.camera_index))


def source_fps(cfg: TrackConfig) -> float:
    """The overlay video's frame rate: ``video_fps``, else the video file's, else 30."""
    if cfg.video_fps is not None:
        return float(cfg.video_fps)
    if cfg.video is not None:
        import cv2

        cap = cv2.VideoCapture(str(cfg.video))
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        cap.release()
        if 1.0 <= fps <= 240.0:
            return fps
    return 30.0


def build_tracker(cfg: TrackConfig) -> Tracker:
    """The camera file read, the source's setting checked and the networks loaded: the Tracker of ``cfg``."""
    K, size = load_camera_file(cfg.camera)
    estimator = Estimator.from_checkpoints(list(cfg.checkpoints), device=cfg.device, settings=cfg.inference,
                                           detector=cfg.detector, runtime=cfg.runtime)
    return Tracker(estimator, K, cfg.track, image_size=size)


def run_track(cfg: TrackConfig, on_frame: Callable[[Frame, list[PoseEstimate], Tracker], None] | None = None,
              tracker: Tracker | None = None) -> TrackSummary:
    """Track every frame of ``cfg``'s source into ``cfg.out`` (see the module docstring). ``tracker``: one built
    already (by default :func:`build_tracker`)."""
    frames = open_source(cfg)  # a source that cannot be opened fails before any network is loaded
    tracker = tracker if tracker is not None else build_tracker(cfg)
    out = claim_output_folder(cfg.out, MADE_BY, "out", apart={"frames": cfg.frames, "models": cfg.models})
    csv_path = out / results_filename(METHOD, DATASET, SPLIT)
    jsonl_path = out / TRACKS_FILE
    results: list[PoseResult] = []
    times: list[float] = []
    n = skipped = 0
    bar = tqdm(unit="frame", desc="track", disable=not cfg.progress)
    start = time.perf_counter()
    note_written(jsonl_path)  # written line by line (a run stopped early keeps its lines)
    try:
        with open(jsonl_path, "w") as jsonl:
            for frame in frames:
                if cfg.max_frames is not None and n >= cfg.max_frames:
                    break
                n += 1
                if frame.image is None:
                    skipped += 1
                    log.warning("frame %d (%s) skipped: %s", frame.index, frame.name, frame.problem)
                    jsonl.write(json.dumps({"frame": frame.index, "name": frame.name, "skipped": frame.problem}) + "\n")
                    continue
                estimates = tracker.update(frame.image)
                times.append(tracker.timings_ms["total"])
                results += [PoseResult(cfg.scene_id, frame.index, e.obj_id, e.score, e.R, e.t,
                                       tracker.timings_ms["total"] / 1e3) for e in estimates]
                jsonl.write(json.dumps(_frame_record(frame, estimates, tracker)) + "\n")
                if on_frame is not None:
                    on_frame(frame, estimates, tracker)
                bar.update(1)
                bar.set_postfix(tracks=sum(t.state != "lost" for t in tracker.tracks),
                                fps=f"{1e3 / max(times[-1], 1e-6):.1f}", refresh=False)
    finally:
        bar.close()
        save_results_csv(csv_path, results)  # the frames done so far, also after an error
    seconds = time.perf_counter() - start
    median = sorted(times)[len(times) // 2] if times else float("nan")
    return TrackSummary(frames=n, skipped=skipped, poses=len(results), tracks=tracker.track_count,
                        fps=round(len(times) / max(seconds, 1e-9), 2), median_ms=round(median, 2),
                        results_csv=str(csv_path), tracks_jsonl=str(jsonl_path))


def _frame_record(frame: Frame, estimates: list[PoseEstimate], tracker: Tracker) -> dict[str, Any]:
    """One line of tracks.jsonl: the frame, whether the detector ran, the tracks and the stage times (ms)."""
    stages: dict[str, float] = dict(tracker.timings_ms)
    for e in estimates:
        for k, v in e.timings_ms.items():
            stages[k] = stages.get(k, 0.0) + v
    return {"frame": frame.index, "name": frame.name, "detector": tracker.detector_ran,
            "tracks": tracker.states(), "poses": [e.track_id for e in estimates],
            "ms": {k: round(v, 3) for k, v in stages.items()}}
