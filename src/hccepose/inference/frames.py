"""The inputs of a video run: frames from a video file, a folder of images or a camera (OpenCV capture), and the
camera matrix from a JSON file.

A source yields ``Frame`` records in order; a frame that cannot be decoded (a corrupt image file, a damaged
packet of a video) comes as ``image=None`` with the reason, so that a long run logs it and goes on. A source that
cannot be opened at all raises MissingPathError / ConfigError naming its setting (``video``, ``frames``,
``camera_index``).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hccepose.core.camera import check_intrinsics
from hccepose.core.errors import ConfigError, MissingPathError

#: the image files a frames folder may hold
FRAME_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: reads in a row that may fail inside a video before it counts as ended
_MAX_BAD_READS = 25


@dataclass
class Frame:
    """One frame: its index (0, 1, ... in the source's order), its name, the RGB uint8 image (None: unreadable)
    and why it could not be read."""

    index: int
    name: str
    image: np.ndarray | None
    problem: str = ""


def folder_frames(folder: str | Path) -> Iterator[Frame]:
    """The images of ``folder`` in name order (MissingPathError naming ``frames`` when it is not a folder or
    holds none)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MissingPathError(f"not a folder: {folder}", field="frames")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in FRAME_SUFFIXES)
    if not files:
        raise MissingPathError(f"{folder} holds no image files ({', '.join(FRAME_SUFFIXES)})", field="frames")
    for k, path in enumerate(files):
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            yield Frame(k, path.name, None, f"{path}: not a readable image")
        else:
            yield Frame(k, path.name, np.ascontiguousarray(bgr[..., ::-1]))


def _capture_frames(cap: cv2.VideoCapture, what: str, frame_count: int) -> Iterator[Frame]:
    """Frames of an opened capture; a failed read before ``frame_count`` (a video's) is a skipped frame, after
    ``_MAX_BAD_READS`` of them in a row (or at the end) the source ends."""
    k, bad = 0, 0
    try:
        while True:
            ok, bgr = cap.read()
            if ok and bgr is not None:
                bad = 0
                yield Frame(k, f"{what}#{k}", np.ascontiguousarray(bgr[..., ::-1]))
            else:
                bad += 1
                if frame_count <= 0 or k >= frame_count or bad > _MAX_BAD_READS:
                    return
                yield Frame(k, f"{what}#{k}", None, f"{what}: frame {k} could not be decoded")
            k += 1
    finally:
        cap.release()


def video_frames(path: str | Path) -> Iterator[Frame]:
    """The frames of a video file (MissingPathError / ConfigError naming ``video`` when it cannot be opened)."""
    path = Path(path)
    if not path.is_file():
        raise MissingPathError(f"no such file: {path}", field="video")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ConfigError(f"{path}: not a video OpenCV can open", field="video")
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    ok, bgr = cap.read()
    if not ok:
        cap.release()
        raise ConfigError(f"{path}: not a video OpenCV can read (no frame decodes)", field="video")
    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
    return _capture_frames(cap, path.name, count)


def camera_frames(index: int) -> Iterator[Frame]:
    """Frames of camera ``index`` (OpenCV's numbering) until it stops; ConfigError naming ``camera_index`` when
    there is no such camera."""
    cap = cv2.VideoCapture(int(index))
    if not cap.isOpened():
        cap.release()
        raise ConfigError(f"no camera with index {index} (OpenCV cannot open it)", field="camera_index")
    return _capture_frames(cap, f"camera{index}", 0)


def load_camera_file(path: str | Path) -> tuple[np.ndarray, tuple[int, int] | None]:
    """K (3, 3) and the image size (width, height) or None from a JSON file: a BOP camera.json (fx, fy, cx, cy
    [, width, height]), an object with ``cam_K`` (9 numbers) or ``K`` (3 x 3 or 9), or a bare 3 x 3 / 9 list.
    ConfigError naming ``camera`` for another shape, MissingPathError when the file is missing."""
    path = Path(path)
    if not path.is_file():
        raise MissingPathError(f"no such file: {path}", field="camera")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not JSON ({exc})", field="camera") from None
    size = None
    if isinstance(data, dict):
        if {"width", "height"} <= set(data):
            size = (int(data["width"]), int(data["height"]))
        if "cam_K" in data or "K" in data:
            values = data.get("cam_K", data.get("K"))
        elif {"fx", "fy", "cx", "cy"} <= set(data):
            values = [data["fx"], 0.0, data["cx"], 0.0, data["fy"], data["cy"], 0.0, 0.0, 1.0]
        else:
            raise ConfigError(f"{path}: no camera matrix (cam_K, K, or fx fy cx cy)", field="camera")
    else:
        values = data
    try:
        K = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}: the camera matrix must be 3 x 3 numbers", field="camera") from None
    if K.size != 9 or K.ndim not in (1, 2) or (K.ndim == 2 and K.shape != (3, 3)):
        raise ConfigError(f"{path}: the camera matrix must be 3 x 3 (or 9 numbers), got shape {K.shape}",
                          field="camera")
    try:
        K = check_intrinsics(K.reshape(3, 3), f"{path}: K")
    except ValueError as exc:
        raise ConfigError(str(exc), field="camera") from None
    return K, size
