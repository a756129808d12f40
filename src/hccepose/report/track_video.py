"""The pictures of a tracking run: each frame with every tracked object's outline (its mesh's silhouette, or its
models_info box without a mesh), its axes (x red, y green, z blue, half the diameter long) and its track id, in
the track's colour; the frames written as an H.264 mp4 through imageio-ffmpeg (the ``video`` extra: it ships its
own ffmpeg binary, so nothing is downloaded at run time); and the page of the run (each track's translation and
rotation over time, from tracks.jsonl)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hccepose.core.camera import check_intrinsics
from hccepose.core.errors import RunError
from hccepose.core.io import atomic_write_text, note_written
from hccepose.core.se3filter import so3_log
from hccepose.mesh import Mesh
from hccepose.render import render_object
from hccepose.report import html
from hccepose.report.figures import new_figure, save_figure
from hccepose.report.viz import _draw_box, box_corners, silhouette_contours

#: track colours (RGB), by track id modulo their number
PALETTE = ((0, 220, 0), (255, 160, 0), (0, 180, 255), (255, 0, 200), (255, 255, 0), (150, 90, 255))
_AXES = ((255, 0, 0), (0, 255, 0), (0, 0, 255))


def track_colour(track_id: int) -> tuple[int, int, int]:
    return PALETTE[int(track_id) % len(PALETTE)]


def draw_track_overlay(image_rgb: np.ndarray, K: np.ndarray, poses: Sequence[Any], infos: Mapping[int, Any],
                       meshes: Mapping[int, Mesh] | None = None, thickness: int = 2) -> np.ndarray:
    """``image_rgb`` (H, W, 3) uint8 with each pose drawn (objects with ``obj_id``, ``R``, ``t``, ``track_id``:
    PoseEstimates of the Tracker); ``infos``: models_info by object id; ``meshes``: for the outlines."""
    image = np.ascontiguousarray(image_rgb).copy()
    K = check_intrinsics(K)
    height, width = image.shape[:2]
    for p in poses:
        R, t = np.asarray(p.R, np.float64), np.asarray(p.t, np.float64).reshape(3)
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))) or t[2] <= 1.0:
            continue
        colour = track_colour(p.track_id if p.track_id is not None else 0)
        info = infos[p.obj_id]
        mesh = (meshes or {}).get(p.obj_id)
        if mesh is not None:
            mask = render_object(mesh, K, R, t, width, height).mask
            cv2.drawContours(image, silhouette_contours(mask), -1, colour, thickness, cv2.LINE_8)
        else:
            _draw_box(image, K, R, t, box_corners(info), colour, thickness)
        _draw_axes(image, K, R, t, 0.5 * float(info.diameter), thickness)
        u, v = K[:2, :2] @ (t[:2] / t[2]) + K[:2, 2]
        if -1e4 < u < 1e4 and -1e4 < v < 1e4:
            cv2.putText(image, f"#{p.track_id}", (int(u) + 4, int(v) - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1)
    return image


def _draw_axes(image: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, length: float, thickness: int):
    points = np.vstack([np.zeros(3), np.eye(3) * length]) @ R.T + t
    if np.any(points[:, 2] <= 1.0):
        return
    uv = np.clip(points[:, :2] / points[:, 2:] @ K[:2, :2].T + K[:2, 2], -1e5, 1e5)
    origin = (int(round(uv[0, 0])), int(round(uv[0, 1])))
    for k in range(3):
        cv2.line(image, origin, (int(round(uv[k + 1, 0])), int(round(uv[k + 1, 1]))), _AXES[k], thickness,
                 cv2.LINE_8)


class OverlayVideo:
    """An mp4 written frame by frame (``write(rgb)``; ``close()`` finishes the file). RunError naming the
    ``video`` extra without imageio-ffmpeg."""

    def __init__(self, path: str | Path, fps: float):
        try:
            import imageio_ffmpeg
        except ImportError:
            raise RunError("the overlay video needs the 'video' extra: pip install 'hccepose[video]' (or leave "
                           "the overlay out)") from None
        self._ffmpeg = imageio_ffmpeg
        self.path, self.fps = Path(path), float(fps)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        note_written(self.path)  # ffmpeg writes it (in the marked output folder's manifest)
        self._writer = None
        self.size: tuple[int, int] | None = None
        self.frames = 0

    def write(self, image_rgb: np.ndarray) -> None:
        """Append one RGB uint8 frame (every frame of one size; odd sides are padded to even ones for H.264)."""
        image = np.asarray(image_rgb)
        h, w = image.shape[:2]
        image = np.pad(image, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        if self._writer is None:
            self.size = (image.shape[1], image.shape[0])
            self._writer = self._ffmpeg.write_frames(str(self.path), self.size, fps=self.fps, codec="libx264",
                                                     pix_fmt_out="yuv420p", macro_block_size=1,
                                                     ffmpeg_log_level="error")
            self._writer.send(None)
        elif (image.shape[1], image.shape[0]) != self.size:
            raise ValueError(f"overlay frame of {w}x{h}, the video is {self.size[0]}x{self.size[1]}")
        self._writer.send(np.ascontiguousarray(image, dtype=np.uint8))
        self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def read_tracks(path: str | Path) -> dict[int, dict[str, list]]:
    """Per track id from tracks.jsonl: ``frame``, ``obj_id``, ``t`` (mm), ``rotvec`` (deg) of its tracked frames."""
    series: dict[int, dict[str, list]] = {}
    for line in Path(path).read_text().splitlines():
        rec = json.loads(line)
        for tr in rec.get("tracks", []):
            if tr["state"] != "tracked" or tr["R"] is None:
                continue
            s = series.setdefault(tr["track_id"], {"frame": [], "obj_id": tr["obj_id"], "t": [], "rotvec": []})
            s["frame"].append(rec["frame"])
            s["t"].append(tr["t"])
            s["rotvec"].append(np.degrees(so3_log(np.array(tr["R"]).reshape(3, 3))).tolist())
    return series


def write_track_page(out: str | Path, tracks_jsonl: str | Path, summary: Mapping[str, Any],
                     video: str | None = None) -> Path:
    """OUT/report.html: the run's summary, the overlay video, and per track its translation (x, y, z mm) and
    rotation (rotation vector, deg) over the frames (OUT/figures/track_ID.png)."""
    out = Path(out)
    series = read_tracks(tracks_jsonl)
    parts = ["<h1>hccepose track</h1>", html.table(["", "value"], [[k, html.fmt(v)] for k, v in summary.items()])]
    if video:
        parts.append(f'<video src="{html.esc(video)}" controls width="640"></video>')
    if not series:
        parts.append(html.note("no track was kept on any frame"))
    for track_id, s in sorted(series.items()):
        fig = new_figure(9, 4.5)
        ax_t, ax_r = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2, sharex=None)
        t, r = np.array(s["t"]), np.array(s["rotvec"])
        for k, name in enumerate("xyz"):
            ax_t.plot(s["frame"], t[:, k], ".-", ms=3, label=f"t{name}")
            ax_r.plot(s["frame"], r[:, k], ".-", ms=3, label=f"r{name}")
        ax_t.set_ylabel("translation (mm)")
        ax_r.set_ylabel("rotation vector (deg)")
        ax_r.set_xlabel("frame")
        ax_t.legend(loc="upper right", fontsize=7)
        ax_r.legend(loc="upper right", fontsize=7)
        fig.tight_layout()
        rel = f"figures/track_{track_id}.png"
        save_figure(fig, out / rel)
        parts.append(f"<h2>track {track_id} (object {s['obj_id']}, {len(s['frame'])} frames)</h2>"
                     + html.img(rel, f"track {track_id}"))
    page = f"<!doctype html><html><head><meta charset='utf-8'><style>{html.CSS}</style></head><body>" \
           + "\n".join(parts) + "</body></html>"
    return atomic_write_text(out / "report.html", page)
