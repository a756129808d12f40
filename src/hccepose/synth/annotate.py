"""Ground truth of one synthetic image: scene depth, full and visible masks and the scene_gt_info numbers.

Every object is rasterised alone (front hits only) in a window of its own: a target's window is the box of
its projected vertices, so that its FULL silhouette is rendered even where it leaves the image (BOP's
``px_count_all`` and ``bbox_obj`` count those pixels too); an occluder's window is that box cut to the image.
The window's intrinsics are K shifted by the window's integer origin, so window pixel (i, j) is image pixel
(x0 + i, y0 + j). The scene depth is the nearest of all objects' depths, taken from the same renders as the
masks, so that masks and depth agree exactly.

Visibility as in BOP (``visib_mode='bop19'``): a pixel of instance k's full mask is visible when
``depth_k - scene_depth <= delta``. Where several target instances pass (touching surfaces), the pixel goes
to the nearest of them, so the visible masks are disjoint.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hccepose.bop import GTInfo
from hccepose.core.geometry import mask_box
from hccepose.mesh import Mesh
from hccepose.render import VisibilityBuffer, rasterise


@dataclass
class Window:
    """Pixel rectangle [x0, x0 + width) x [y0, y0 + height) in image pixel coordinates."""

    x0: int
    y0: int
    width: int
    height: int


@dataclass
class ImageAnnotation:
    """``depth`` (H, W) float64 mm of the nearest surface (0 where none); per target instance: ``masks`` and
    ``masks_visib`` (bool (H, W), in the image) and ``infos`` (GTInfo before depth quantisation;
    px_count_valid counts mask pixels with depth > 0)."""

    depth: np.ndarray
    masks: list[np.ndarray]
    masks_visib: list[np.ndarray]
    infos: list[GTInfo]


def projected_window(mesh: Mesh, K: np.ndarray, R: np.ndarray, t: np.ndarray, margin: int = 1) -> Window:
    """Window of pixel centres that can be inside the projection of ``mesh`` at (R, t): the box of its
    projected vertices (the silhouette lies in their convex hull), widened by ``margin`` px. The mesh must
    be in front of the camera."""
    X = mesh.vertices @ R.T + t
    if X[:, 2].min() <= 0:
        raise ValueError("projected_window: the mesh reaches behind the camera (a vertex has z <= 0)")
    uv = X[:, :2] / X[:, 2:3] @ K[:2, :2].T + K[:2, 2]
    lo = np.floor(uv.min(axis=0)).astype(int) - margin
    hi = np.ceil(uv.max(axis=0)).astype(int) + margin
    return Window(int(lo[0]), int(lo[1]), int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1))


def shifted_camera(K: np.ndarray, window: Window) -> np.ndarray:
    """Intrinsics of the window: image point (u, v) becomes window point (u - x0, v - y0)."""
    Kw = np.array(K, dtype=np.float64)
    Kw[0, 2] -= window.x0
    Kw[1, 2] -= window.y0
    return Kw


def clip_window(w: Window, width: int, height: int) -> Window | None:
    """The part of ``w`` inside the image, or None if there is none."""
    x0, y0 = max(w.x0, 0), max(w.y0, 0)
    x1, y1 = min(w.x0 + w.width, width), min(w.y0 + w.height, height)
    return None if x1 <= x0 or y1 <= y0 else Window(x0, y0, x1 - x0, y1 - y0)


def _paste(src: np.ndarray, win: Window, width: int, height: int, fill) -> np.ndarray:
    """The image-sized array holding ``src`` (window-sized) at ``win``, ``fill`` elsewhere."""
    out = np.full((height, width), fill, dtype=src.dtype)
    c = clip_window(win, width, height)
    if c is not None:
        out[c.y0 : c.y0 + c.height, c.x0 : c.x0 + c.width] = src[
            c.y0 - win.y0 : c.y0 - win.y0 + c.height, c.x0 - win.x0 : c.x0 - win.x0 + c.width]
    return out


def _front(mesh: Mesh, K: np.ndarray, R: np.ndarray, t: np.ndarray, win: Window) -> VisibilityBuffer:
    """Front-only visibility buffer of one posed mesh in a window (``front_z`` exact, +inf where none)."""
    return rasterise(mesh.vertices @ R.T + t, mesh.faces, shifted_camera(K, win), win.width, win.height, back=False)


def annotate_image(targets: Sequence[tuple[Mesh, np.ndarray, np.ndarray]],
                   occluders: Sequence[tuple[Mesh, np.ndarray, np.ndarray]], K: np.ndarray, width: int,
                   height: int, delta: float = 5.0, max_window_px: int = 16_000_000) -> ImageAnnotation:
    """Depth, masks and gt_info of an image with ``targets`` (annotated) and ``occluders`` (distractors,
    ground plane), each a (mesh, R, t) in the camera frame. A target window above ``max_window_px`` pixels
    (an object very close to the camera) raises ValueError."""
    K = np.asarray(K, dtype=np.float64)
    depth = np.full((height, width), np.inf)
    full_masks, full_counts, boxes, target_depths = [], [], [], []
    for k, (mesh, R, t) in enumerate(targets):
        win = projected_window(mesh, K, R, t)
        if win.width * win.height > max_window_px:
            raise ValueError(f"target {k}: its silhouette window {win.width}x{win.height} px is too large "
                             f"(object too close to the camera)")
        buf = _front(mesh, K, R, t, win)
        full_counts.append(int(buf.mask.sum()))
        boxes.append(mask_box(buf.mask, win.x0, win.y0))
        mask = _paste(buf.mask, win, width, height, False)
        d = np.where(mask, _paste(buf.front_z, win, width, height, np.inf), np.inf)
        full_masks.append(mask)
        target_depths.append(d)
        np.minimum(depth, d, out=depth)
    for mesh, R, t in occluders:
        win = clip_window(projected_window(mesh, K, R, t), width, height)
        if win is None:
            continue
        np.minimum(depth, _paste(_front(mesh, K, R, t, win).front_z, win, width, height, np.inf), out=depth)

    n = len(targets)
    masks_visib = [np.zeros((height, width), bool) for _ in range(n)]
    if n:
        stack = np.stack(target_depths)  # (n, H, W), inf outside each full mask
        with np.errstate(invalid="ignore"):  # inf - inf outside the masks: NaN, never <= delta
            cand = np.where(stack - depth[None] <= delta, stack, np.inf)
        owner = np.argmin(cand, axis=0)
        seen = np.isfinite(cand.min(axis=0))
        masks_visib = [seen & (owner == k) for k in range(n)]
    has_depth = np.isfinite(depth)
    infos = []
    for k in range(n):
        visib = int(masks_visib[k].sum())
        infos.append(GTInfo(
            bbox_obj=boxes[k], bbox_visib=mask_box(masks_visib[k]), px_count_all=full_counts[k],
            px_count_valid=int((full_masks[k] & has_depth).sum()), px_count_visib=visib,
            visib_fract=visib / full_counts[k] if full_counts[k] else 0.0))
    return ImageAnnotation(np.where(has_depth, depth, 0.0), full_masks, masks_visib, infos)
