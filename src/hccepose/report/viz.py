"""Pictures of estimates: pose overlays (model contour and 3D box), coordinate colours, the code-map strip.

Every function is pure: it takes arrays and returns a new RGB uint8 image (H, W, 3); nothing opens a window.
Colours are RGB tuples. Drawing uses OpenCV without anti-aliasing, so a drawn pixel has exactly the colour asked
for (what the tests check).

Code-map strip layout (:func:`strip_layout`): two rows of tiles of the maps' size (h, w), each tile with a
label band of :data:`LABEL_H` pixels above it, framed in grey, :data:`GAP` pixels between and around tiles.
Row 0 holds the mask, the front xyz colours and the front code levels C1..CL; row 1 an empty tile, the back
xyz colours and the back levels. Level tile i shows the codes (x_i, y_i, z_i) of that level as (R, G, B).
"""

from __future__ import annotations

from itertools import product
from pathlib import Path

import cv2
import numpy as np

from hccepose.core import codec
from hccepose.core.camera import check_intrinsics
from hccepose.core.geometry import project
from hccepose.core.io import atomic_write
from hccepose.mesh import Mesh
from hccepose.render import render_object

#: height of the label band above each strip tile, and the gap between tiles (pixels)
LABEL_H = 14
GAP = 2
_BACKGROUND = 255  # strip background (white); tiles are black outside the mask
_FRAME = (160, 160, 160)
_MIN_Z_MM = 1e-3

# the 12 edges of a box whose corner k has bits (x, y, z) = (k >> 2 & 1, k >> 1 & 1, k & 1)
_CORNER_BITS = np.array(list(product((0, 1), repeat=3)), dtype=np.float64)
BOX_EDGES = tuple((a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1)


def _rgb(image: np.ndarray, name: str = "image_rgb") -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"{name} must be an RGB uint8 array (H, W, 3), got {image.dtype} {image.shape}")
    return image


def _colour(c, name: str) -> tuple[int, int, int]:
    try:
        values = tuple(int(v) for v in c)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an (R, G, B) tuple, got {c!r}") from None
    if len(values) != 3 or not all(0 <= v <= 255 for v in values):
        raise ValueError(f"{name} must be an (R, G, B) tuple of 0..255 values, got {c!r}")
    return values


def box_corners(source: Mesh | object) -> np.ndarray:
    """The 8 corners (8, 3) mm of an axis-aligned box: a ModelInfo's (min_xyz, size_xyz) or a mesh's extent.
    Corner k has bits (x, y, z) = (k >> 2 & 1, k >> 1 & 1, k & 1): 0 the minimum, 1 the maximum."""
    if isinstance(source, Mesh):
        lo, hi = source.vertices.min(axis=0), source.vertices.max(axis=0)
    elif hasattr(source, "min_xyz") and hasattr(source, "size_xyz"):
        lo = np.asarray(source.min_xyz, dtype=np.float64).reshape(3)
        hi = lo + np.asarray(source.size_xyz, dtype=np.float64).reshape(3)
    else:
        raise TypeError(f"box_corners needs a Mesh or a ModelInfo, got {type(source).__name__}")
    return lo + _CORNER_BITS * (hi - lo)


def silhouette_contours(mask: np.ndarray) -> list[np.ndarray]:
    """External contours of a bool mask (OpenCV point lists, every boundary pixel kept)."""
    contours, _ = cv2.findContours(np.ascontiguousarray(mask, dtype=np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    return list(contours)


def _draw_box(image: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, corners: np.ndarray,
              colour: tuple[int, int, int], thickness: int) -> None:
    z = (corners @ R.T + t)[:, 2]
    uv = project(K, R, t, corners)
    shift = 4
    limit = 1e5  # keep far-off points inside OpenCV's integer range; lines are clipped to the image anyway
    pts = np.round(np.clip(uv, -limit, limit) * (1 << shift)).astype(np.int64)
    for a, b in BOX_EDGES:
        if z[a] > _MIN_Z_MM and z[b] > _MIN_Z_MM:
            cv2.line(image, (int(pts[a, 0]), int(pts[a, 1])), (int(pts[b, 0]), int(pts[b, 1])), colour,
                     thickness, cv2.LINE_8, shift)


def _pose(R, t, name: str) -> tuple[np.ndarray, np.ndarray]:
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,) or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise ValueError(f"{name} must be a finite R (3, 3) and t (3,), got shapes {R.shape} and {t.shape}")
    return R, t


def draw_pose_overlay(
    image_rgb: np.ndarray,
    K: np.ndarray,
    mesh: Mesh,
    R: np.ndarray,
    t: np.ndarray,
    color: tuple[int, int, int] = (0, 255, 0),
    gt_pose: tuple[np.ndarray, np.ndarray] | None = None,
    gt_color: tuple[int, int, int] = (255, 0, 0),
    box3d: bool = True,
    info: object | None = None,
    thickness: int | None = None,
) -> np.ndarray:
    """The image with the model's silhouette contour (rendered, then traced with cv2.findContours) and its
    projected 3D bounding box at the estimated pose in ``color``, and at ``gt_pose`` (R, t) in ``gt_color``
    underneath. The box is ``info``'s models_info box when given, else the mesh's extent. ``thickness``
    defaults to max(1, round(min(H, W) / 240)) pixels."""
    image = _rgb(image_rgb).copy()
    K = check_intrinsics(K)
    height, width = image.shape[:2]
    if thickness is None:
        thickness = max(1, round(min(height, width) / 240))
    corners = box_corners(info if info is not None else mesh)
    layers = []
    if gt_pose is not None:
        layers.append((*_pose(*gt_pose, "gt_pose"), _colour(gt_color, "gt_color")))
    layers.append((*_pose(R, t, "estimated pose"), _colour(color, "color")))
    for R_i, t_i, colour in layers:
        mask = render_object(mesh, K, R_i, t_i, width, height).mask
        cv2.drawContours(image, silhouette_contours(mask), -1, colour, thickness, cv2.LINE_8)
        if box3d:
            _draw_box(image, K, R_i, t_i, corners, colour, thickness)
    return image


def coordinate_colours(xyz_mm: np.ndarray, info: object, mask: np.ndarray) -> np.ndarray:
    """Object coordinates (H, W, 3) mm as colours: (x, y, z) normalised with the models_info box
    (codec.normalise), clipped to [0, 1], times 255; black outside ``mask``."""
    xyz = np.asarray(xyz_mm, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if xyz.ndim != 3 or xyz.shape[2] != 3 or mask.shape != xyz.shape[:2]:
        raise ValueError(f"xyz_mm must be (H, W, 3) and mask (H, W); got {xyz.shape} and {mask.shape}")
    return _unit_to_rgb(codec.normalise(xyz, info), mask)


def _unit_to_rgb(values01: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = np.round(np.clip(np.nan_to_num(values01), 0.0, 1.0) * 255.0).astype(np.uint8)
    out[~mask] = 0
    return out


def strip_columns(scheme: str = "hcce", levels: int = 8) -> int:
    """Tiles per strip row: mask (or blank), xyz, and one per code level (1 for cce)."""
    return 2 + code_levels(scheme, levels)


def code_levels(scheme: str, levels: int) -> int:
    """Levels a code of this scheme has (cce: 1)."""
    return codec.code_channels(scheme, levels) // 3


def strip_layout(h: int, w: int, scheme: str = "hcce", levels: int = 8) -> dict[str, tuple[int, int]]:
    """Top-left (row, col) pixel of every tile of a code-map strip of (h, w) maps: keys ``mask``,
    ``front_xyz``, ``back_xyz``, ``front_C{i}``, ``back_C{i}`` (i = 1..L); plus ``size`` = (height, width)."""
    n_levels = code_levels(scheme, levels)

    def origin(row: int, col: int) -> tuple[int, int]:
        return row * (LABEL_H + h + GAP) + LABEL_H, GAP + col * (w + GAP)

    layout = {"mask": origin(0, 0), "front_xyz": origin(0, 1), "back_xyz": origin(1, 1)}
    for i in range(n_levels):
        layout[f"front_C{i + 1}"] = origin(0, 2 + i)
        layout[f"back_C{i + 1}"] = origin(1, 2 + i)
    cols = strip_columns(scheme, levels)
    layout["size"] = (2 * (LABEL_H + h + GAP), cols * w + (cols + 1) * GAP)
    return layout


def codes_hwc(codes, shape: tuple[int, int], channels: int) -> np.ndarray:
    """Both surfaces' codes as (h, w, 2C) float, from (2C, h, w) (as predict saves them) or (h, w, 2C)."""
    c = np.asarray(codes, dtype=np.float64)
    if c.shape == (channels, *shape):
        return np.moveaxis(c, 0, -1)
    if c.shape == (*shape, channels):
        return c
    raise ValueError(f"codes must have shape ({channels}, {shape[0]}, {shape[1]}) or "
                     f"({shape[0]}, {shape[1]}, {channels}), got {c.shape}")


def _label(image: np.ndarray, text: str, x0: int, y0: int, width: int) -> None:
    """Black text centred in the label band above a tile, shrunk to the tile's width and clipped to it."""
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.32
    (tw, _), _ = cv2.getTextSize(text, font, scale, 1)
    if tw > width - 2:
        scale *= max(width - 2, 1) / tw
        (tw, _), _ = cv2.getTextSize(text, font, scale, 1)
    band = image[y0 - LABEL_H:y0, x0:x0 + width]  # a view: drawing stays inside the band
    cv2.putText(band, text, (max(0, (width - tw) // 2), LABEL_H - 4), font, scale, (0, 0, 0), 1, cv2.LINE_AA)


def code_map_strip(
    mask: np.ndarray,
    front_xyz: np.ndarray,
    back_xyz: np.ndarray,
    info: object,
    codes: np.ndarray | None = None,
    scheme: str = "hcce",
    levels: int = 8,
) -> np.ndarray:
    """The paper-figure strip of one estimate: mask, front and back xyz as colours, and the code levels
    C1..CL of both surfaces (layout: :func:`strip_layout`). ``codes`` are the network's (sigmoid) codes,
    (2C, h, w) or (h, w, 2C) in the channel order [front x1..xL, y1..yL, z1..zL, back ...]; when None they are
    encoded from the xyz maps (codec.encode of the normalised coordinates)."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"mask must be (h, w), got shape {mask.shape}")
    h, w = mask.shape
    channels = codec.code_channels(scheme, levels)
    n_levels = channels // 3
    surfaces = {"front": np.asarray(front_xyz, dtype=np.float64), "back": np.asarray(back_xyz, dtype=np.float64)}
    for name, xyz in surfaces.items():
        if xyz.shape != (h, w, 3):
            raise ValueError(f"{name}_xyz must have shape ({h}, {w}, 3) like the mask, got {xyz.shape}")
    if codes is None:
        both = encode_surfaces(surfaces["front"], surfaces["back"], info, scheme, levels)
    else:
        both = codes_hwc(codes, (h, w), 2 * channels)
    layout = strip_layout(h, w, scheme, levels)
    strip = np.full((*layout["size"], 3), _BACKGROUND, dtype=np.uint8)

    def put(key: str, tile: np.ndarray, text: str) -> None:
        y0, x0 = layout[key]
        cv2.rectangle(strip, (x0 - 1, y0 - 1), (x0 + w, y0 + h), _FRAME, 1)  # a frame in the gap around the tile
        strip[y0:y0 + h, x0:x0 + w] = tile
        _label(strip, text, x0, y0, w)

    put("mask", np.repeat(mask[..., None], 3, axis=2).astype(np.uint8) * 255, "mask")
    for s_index, (name, xyz) in enumerate(surfaces.items()):
        put(f"{name}_xyz", coordinate_colours(xyz, info, mask), f"{name} xyz")
        for i in range(n_levels):
            put(f"{name}_C{i + 1}", level_rgb(both, s_index, i, scheme, levels, mask), f"{name[0]} C{i + 1}")
    return strip


def encode_surfaces(front_xyz: np.ndarray, back_xyz: np.ndarray, info: object, scheme: str = "hcce",
                    levels: int = 8) -> np.ndarray:
    """Both surfaces' codes (h, w, 2C) of xyz maps (mm): codec.encode of the normalised, clipped coordinates."""
    return np.concatenate([codec.encode(np.clip(codec.normalise(np.asarray(xyz, dtype=np.float64), info), 0.0,
                                                1.0), scheme, levels) for xyz in (front_xyz, back_xyz)], axis=-1)


def level_channels(surface: int, level: int, scheme: str = "hcce", levels: int = 8) -> list[int]:
    """The channels (x, y, z) of code level ``level`` (0-based) of ``surface`` (0 front, 1 back) in the
    order [front x1..xL, y1..yL, z1..zL, back ...]."""
    channels = codec.code_channels(scheme, levels)
    n = channels // 3
    if not (0 <= level < n and surface in (0, 1)):
        raise ValueError(f"level must be in 0..{n - 1} and surface 0 or 1, got {level} and {surface}")
    return [surface * channels + level, surface * channels + n + level, surface * channels + 2 * n + level]


def level_rgb(codes: np.ndarray, surface: int, level: int, scheme: str, levels: int, mask: np.ndarray) -> np.ndarray:
    """Code level ``level`` of ``surface`` of (h, w, 2C) codes as an RGB tile: (x, y, z) codes as (R, G, B),
    black outside ``mask``."""
    return _unit_to_rgb(codes[..., level_channels(surface, level, scheme, levels)], np.asarray(mask, dtype=bool))


def save_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an RGB uint8 image as PNG (creating the folder); returns the path."""
    rgb = _rgb(rgb, "rgb")
    path = Path(path)
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)

    def writer(tmp: Path) -> None:
        if not cv2.imwrite(str(tmp), bgr):
            raise OSError(f"{path}: could not write the PNG")

    return atomic_write(path, writer)
