"""The coordinate-maps file (``coords/*.npz`` of a prediction folder): one estimate's decoded front/back
object coordinates in its crop, with the crop and K, so that evaluation and the report can read them back.
The project's own companion to the BOP results CSV."""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hccepose.core.geometry import CropBox
from hccepose.core.io import atomic_save_npz


@dataclass
class CoordinateMaps:
    """One estimate's decoded maps in its crop (object frame, mm) and where the crop lies in the image."""

    scene_id: int
    im_id: int
    obj_id: int
    mask: np.ndarray
    front_xyz: np.ndarray
    back_xyz: np.ndarray
    crop: CropBox
    K: np.ndarray


def coordinate_maps_name(scene_id: int, im_id: int, obj_id: int, index: int) -> str:
    return f"{scene_id:06d}_{im_id:06d}_{obj_id:06d}_{index:02d}.npz"


def save_coordinate_maps(path: Path, maps: CoordinateMaps, codes: np.ndarray | None = None) -> Path:
    """Write one estimate's maps (and, optionally, its predicted codes [2C, h, w] as float16) to ``path``."""
    path = Path(path)
    extra = {} if codes is None else {"codes": np.asarray(codes, dtype=np.float16)}
    atomic_save_npz(
        path,
        ids=np.array([maps.scene_id, maps.im_id, maps.obj_id]),
        mask=maps.mask.astype(bool),
        front_xyz=maps.front_xyz.astype(np.float32),
        back_xyz=maps.back_xyz.astype(np.float32),
        crop=np.array([maps.crop.cx, maps.crop.cy, maps.crop.side]),
        K=np.asarray(maps.K, dtype=np.float64),
        **extra,
    )
    return path


def load_coordinate_maps(path: Path) -> CoordinateMaps:
    """Read one coordinate-maps file; ValueError naming it when it is not one (truncated, wrong keys)."""
    try:
        with np.load(path) as data:
            scene_id, im_id, obj_id = (int(v) for v in data["ids"])
            return CoordinateMaps(
                scene_id, im_id, obj_id, data["mask"], data["front_xyz"], data["back_xyz"],
                CropBox(*(float(v) for v in data["crop"])), data["K"],
            )
    except (OSError, KeyError, ValueError, TypeError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a coordinate-maps file ({exc})") from exc
