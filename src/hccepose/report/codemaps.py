"""Code maps of one estimate in the report: the compact strip (viz.code_map_strip) and the comparison figure,
predicted codes beside the GT codes of the same crop, level by level.

Comparison figure layout (:func:`plot_code_comparison`): one column per tile kind (mask, xyz colours, code
levels C1..CL) and the rows front predicted, front GT, back predicted, back GT, so that each level's
prediction sits right above its target. A level tile shows the three axes' codes of that level as (R, G, B):
all axes stay in one tile per level (three grey tiles per level would triple a figure that is already
2 + L tiles wide), and where one axis is wrong its colour channel is visibly off. Under each GT level tile,
the mean |predicted − GT| code over the pixels inside both masks says how far each level is off. The GT codes
are rendered from the mesh at the GT pose for the very crop the network saw (render.render_labels, in the
symmetry-canonical label frame, then codec.encode), with the models_info box the network was trained with.
"""

from __future__ import annotations

import logging
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hccepose.bop import ModelInfo
from hccepose.core import codec
from hccepose.core.geometry import CropBox
from hccepose.render import render_labels
from hccepose.report import viz
from hccepose.report.figures import new_figure, save_figure
from hccepose.report.inputs import inside

log = logging.getLogger(__name__)

#: inches per tile of the comparison figure (at figures.DPI 90: about 110 px per map)
TILE_IN = 1.25


@dataclass
class Surfaces:
    """One estimate's (or its GT's) maps in a crop: mask (h, w), front/back xyz (h, w, 3) mm, codes (h, w, 2C)."""

    mask: np.ndarray
    front: np.ndarray
    back: np.ndarray
    codes: np.ndarray | None = None


@dataclass
class SavedMaps:
    """A coords/*.npz file: the predicted surfaces, the crop and K they were predicted in."""

    surfaces: Surfaces
    crop: CropBox | None
    K: np.ndarray | None


class MapsUnavailable(Exception):
    """The maps of an estimate cannot be shown; the message says why (it becomes a note on the page)."""


def read_maps(pred_dir: Path, coords_file: object) -> SavedMaps:
    """The saved maps of an estimate (``coords_file`` relative to the prediction folder); MapsUnavailable."""
    if not coords_file:
        raise MapsUnavailable("no coordinate maps saved for this estimate (predict ran without saving them): no "
                              "code maps")
    npz = inside(pred_dir, coords_file)
    if npz is None:
        raise MapsUnavailable(f"coordinate maps path {str(coords_file)!r} is not a file inside the prediction "
                              f"folder: not read, no code maps")
    try:
        with np.load(npz) as data:
            mask = data["mask"].astype(bool)
            front, back = data["front_xyz"].astype(np.float64), data["back_xyz"].astype(np.float64)
            codes = data["codes"].astype(np.float32) if "codes" in data else None
            crop = CropBox(*(float(v) for v in data["crop"])) if "crop" in data else None
            K = data["K"].astype(np.float64) if "K" in data else None
    except (OSError, KeyError, ValueError, TypeError, zipfile.BadZipFile) as exc:
        raise MapsUnavailable(f"coordinate maps {coords_file} unreadable ({exc}): no code maps") from exc
    if not mask.any():
        raise MapsUnavailable("empty predicted mask: no code maps")
    return SavedMaps(Surfaces(mask, front, back, codes), crop, K)


def box_from_maps(surfaces: Surfaces) -> ModelInfo:
    """A stand-in models_info box: the extent of the predicted coordinates."""
    pts = np.concatenate([surfaces.front[surfaces.mask], surfaces.back[surfaces.mask]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    size = np.maximum(hi - lo, 1e-6)
    return ModelInfo(diameter=float(np.linalg.norm(size)), min_xyz=lo, size_xyz=size)


def predicted_codes(surfaces: Surfaces, info, scheme: str, levels: int) -> tuple[np.ndarray, str]:
    """(h, w, 2C) codes as the network predicted them when saved and usable, else encoded from the decoded
    xyz; with a caption saying which."""
    channels = 2 * codec.code_channels(scheme, levels)
    if surfaces.codes is not None:
        try:
            return viz.codes_hwc(surfaces.codes, surfaces.mask.shape, channels), "codes as predicted (sigmoid)"
        except ValueError as exc:
            return (viz.encode_surfaces(surfaces.front, surfaces.back, info, scheme, levels),
                    f"saved codes unusable ({exc}), re-encoded from the decoded xyz")
    return (viz.encode_surfaces(surfaces.front, surfaces.back, info, scheme, levels),
            "codes re-encoded from the decoded xyz (none saved)")


def gt_surfaces(mesh, info, K: np.ndarray, crop: CropBox, gt_pose, size: int, scheme: str,
                levels: int) -> Surfaces:
    """The GT labels of a crop: rendered from the mesh at the GT pose (canonical for symmetries), encoded."""
    R, t = gt_pose
    labels = render_labels(mesh, info, K, R, t, crop, size)
    front, back = labels.front_xyz.astype(np.float64), labels.back_xyz.astype(np.float64)
    return Surfaces(labels.mask, front, back, viz.encode_surfaces(front, back, info, scheme, levels))


def level_differences(pred: Surfaces, gt: Surfaces, scheme: str, levels: int) -> np.ndarray:
    """(2, L): mean |predicted − GT| code of each surface and level over the pixels inside both masks (NaN
    when the masks do not overlap)."""
    both = pred.mask & gt.mask
    n = viz.code_levels(scheme, levels)
    out = np.full((2, n), np.nan)
    if both.any():
        for s in (0, 1):
            for i in range(n):
                ch = viz.level_channels(s, i, scheme, levels)
                out[s, i] = float(np.mean(np.abs(pred.codes[both][:, ch] - gt.codes[both][:, ch])))
    return out


def _rows(pred: Surfaces, gt: Surfaces | None) -> list[tuple[str, int, Surfaces]]:
    rows = [("front predicted", 0, pred)] + ([("front GT", 0, gt)] if gt is not None else [])
    return rows + [("back predicted", 1, pred)] + ([("back GT", 1, gt)] if gt is not None else [])


def plot_code_comparison(pred: Surfaces, gt: Surfaces | None, info, scheme: str, levels: int, path: Path) -> Path:
    """Write the comparison figure (module docstring) of ``pred`` and, when given, ``gt``; returns ``path``."""
    n = viz.code_levels(scheme, levels)
    rows = _rows(pred, gt)
    diffs = level_differences(pred, gt, scheme, levels) if gt is not None else None
    fig = new_figure(TILE_IN * (n + 2) + 0.5, TILE_IN * 1.18 * len(rows) + 0.3)
    for r, (label, surface, maps) in enumerate(rows):
        tiles = [np.repeat(maps.mask[..., None], 3, axis=2).astype(np.uint8) * 255,
                 viz.coordinate_colours(maps.front if surface == 0 else maps.back, info, maps.mask)]
        tiles += [viz.level_rgb(maps.codes, surface, i, scheme, levels, maps.mask) for i in range(n)]
        titles = ["mask", "xyz"] + [f"C{i + 1}" for i in range(n)]
        for c, tile in enumerate(tiles):
            ax = fig.add_subplot(len(rows), n + 2, r * (n + 2) + c + 1)
            ax.imshow(tile, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(titles[c], fontsize=10)
            if c == 0:
                ax.set_ylabel(label, fontsize=9)
            if diffs is not None and maps is gt and c >= 2:
                value = diffs[surface, c - 2]
                ax.set_xlabel("–" if not np.isfinite(value) else f"|Δ| {value:.2f}", fontsize=8)
    fig.subplots_adjust(left=0.04, right=0.995, top=0.93, bottom=0.04, wspace=0.06, hspace=0.3)
    return save_figure(fig, path)
