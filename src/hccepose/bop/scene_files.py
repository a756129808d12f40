"""camera.json and the per-scene files scene_camera.json, scene_gt.json, scene_gt_info.json."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hccepose.bop._util import (
    as_float,
    as_floats,
    as_int,
    as_ints,
    check_finite,
    floats_list,
    get_field,
    int_key,
    read_json,
    require_dict,
    require_list,
    write_json,
)
from hccepose.bop.errors import BopFormatError
from hccepose.core.camera import check_intrinsics
from hccepose.core.deprecation import deprecated_alias
from hccepose.core.geometry import translation_problem
from hccepose.core.records import ArrayRecord, array_field


@dataclass(eq=False)
class CameraInfo(ArrayRecord):
    """Intrinsics K (3,3), depth scale (depth_mm = png value * depth_scale), optional world-to-camera pose
    and image size."""

    K: np.ndarray
    depth_scale: float = 1.0
    R_w2c: np.ndarray | None = None
    t_w2c: np.ndarray | None = None
    width: int | None = None
    height: int | None = None

    def __post_init__(self) -> None:
        self.K = array_field(self.K, (3, 3), "CameraInfo.K")
        self.depth_scale = float(self.depth_scale)
        if self.R_w2c is not None:
            self.R_w2c = array_field(self.R_w2c, (3, 3), "CameraInfo.R_w2c")
        if self.t_w2c is not None:
            self.t_w2c = array_field(self.t_w2c, (3,), "CameraInfo.t_w2c")
        if (self.R_w2c is None) != (self.t_w2c is None):
            raise ValueError("CameraInfo: R_w2c and t_w2c must be given together")


@dataclass(eq=False)
class GTInstance(ArrayRecord):
    """One ground-truth object instance: x_cam = R @ x_model + t (mm)."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        self.obj_id = int(self.obj_id)
        self.R = array_field(self.R, (3, 3), "GTInstance.R")
        self.t = array_field(self.t, (3,), "GTInstance.t")


@dataclass
class GTInfo:
    """scene_gt_info entry: boxes [x, y, w, h] (ints, w = x_max - x_min), pixel counts, visible fraction."""

    bbox_obj: tuple[int, int, int, int]
    bbox_visib: tuple[int, int, int, int]
    px_count_all: int
    px_count_valid: int
    px_count_visib: int
    visib_fract: float

    def __post_init__(self) -> None:
        self.bbox_obj = tuple(int(v) for v in self.bbox_obj)  # type: ignore[assignment]
        self.bbox_visib = tuple(int(v) for v in self.bbox_visib)  # type: ignore[assignment]
        if len(self.bbox_obj) != 4 or len(self.bbox_visib) != 4:
            raise ValueError("GTInfo: bbox_obj and bbox_visib must have 4 values [x, y, w, h]")
        self.visib_fract = float(self.visib_fract)


# ---------------------------------------------------------------- parsing single entries (used lazily by BopScene)


def validate_camera(cam: CameraInfo, where: str) -> CameraInfo:
    """Range checks of a camera: depth_scale > 0, cam_K a pinhole K (:func:`hccepose.core.camera.check_intrinsics`:
    finite, fx, fy > 0, [[fx, s, cx], [0, fy, cy], [0, 0, 1]]), width/height >= 1 when given."""
    if not cam.depth_scale > 0:
        raise BopFormatError(f"{where}: field 'depth_scale' must be > 0, got {cam.depth_scale}")
    try:
        check_intrinsics(cam.K, name=f"{where}: field 'cam_K'")
    except ValueError as exc:
        raise BopFormatError(str(exc)) from None
    for name in ("width", "height"):
        value = getattr(cam, name)
        if value is not None and value < 1:
            raise BopFormatError(f"{where}: field '{name}' must be >= 1, got {value}")
    return cam


def parse_camera_entry(entry: Any, where: str) -> CameraInfo:
    """One scene_camera.json entry -> CameraInfo."""
    entry = require_dict(entry, where)
    K = as_floats(get_field(entry, "cam_K", where), 9, "cam_K", where).reshape(3, 3)
    depth_scale = as_float(entry.get("depth_scale", 1.0), "depth_scale", where)
    R = t = None
    if "cam_R_w2c" in entry or "cam_t_w2c" in entry:
        R = as_floats(get_field(entry, "cam_R_w2c", where), 9, "cam_R_w2c", where).reshape(3, 3)
        t = as_floats(get_field(entry, "cam_t_w2c", where), 3, "cam_t_w2c", where)
    width = as_int(entry["width"], "width", where) if "width" in entry else None
    height = as_int(entry["height"], "height", where) if "height" in entry else None
    return validate_camera(CameraInfo(K=K, depth_scale=depth_scale, R_w2c=R, t_w2c=t, width=width, height=height),
                           where)


def parse_gt_list(entries: Any, where: str) -> list[GTInstance]:
    """One image's scene_gt.json list -> [GTInstance]."""
    out = []
    for k, e in enumerate(require_list(entries, where)):
        w = f"{where}, instance {k}"
        obj_id = as_int(get_field(e, "obj_id", w), "obj_id", w)
        R = as_floats(get_field(e, "cam_R_m2c", w), 9, "cam_R_m2c", w).reshape(3, 3)
        t = as_floats(get_field(e, "cam_t_m2c", w), 3, "cam_t_m2c", w)
        problem = translation_problem(t)
        if problem is not None:
            raise BopFormatError(f"{w}: field 'cam_t_m2c' {problem}")
        out.append(GTInstance(obj_id=obj_id, R=R, t=t))
    return out


def parse_gt_info_list(entries: Any, where: str) -> list[GTInfo]:
    """One image's scene_gt_info.json list -> [GTInfo]."""
    out = []
    for k, e in enumerate(require_list(entries, where)):
        w = f"{where}, instance {k}"
        out.append(
            GTInfo(
                bbox_obj=as_ints(get_field(e, "bbox_obj", w), 4, "bbox_obj", w),  # type: ignore[arg-type]
                bbox_visib=as_ints(get_field(e, "bbox_visib", w), 4, "bbox_visib", w),  # type: ignore[arg-type]
                px_count_all=as_int(get_field(e, "px_count_all", w), "px_count_all", w),
                px_count_valid=as_int(get_field(e, "px_count_valid", w), "px_count_valid", w),
                px_count_visib=as_int(get_field(e, "px_count_visib", w), "px_count_visib", w),
                visib_fract=as_float(get_field(e, "visib_fract", w), "visib_fract", w),
            )
        )
        if not 0.0 <= out[-1].visib_fract <= 1.0:
            raise BopFormatError(f"{w}: field 'visib_fract' must be in [0, 1], got {out[-1].visib_fract}")
    return out


def _per_image(path: str | Path, parse: Any) -> dict:
    data = require_dict(read_json(path), str(path))
    items = {int_key(k, str(path)): v for k, v in data.items()}
    return {im_id: parse(items[im_id], f"{path}: image {im_id}") for im_id in sorted(items)}


# ---------------------------------------------------------------- whole-file readers


def load_camera_json(path: str | Path) -> CameraInfo:
    """Dataset-level camera.json (cx, cy, fx, fy, width, height, depth_scale) -> CameraInfo."""
    where = str(path)
    d = require_dict(read_json(path), where)
    fx, fy, cx, cy = (as_float(get_field(d, k, where), k, where) for k in ("fx", "fy", "cx", "cy"))
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return validate_camera(CameraInfo(
        K=K,
        depth_scale=as_float(d.get("depth_scale", 1.0), "depth_scale", where),
        width=as_int(get_field(d, "width", where), "width", where),
        height=as_int(get_field(d, "height", where), "height", where),
    ), where)


def load_scene_camera(path: str | Path) -> dict[int, CameraInfo]:
    """scene_camera.json -> {im_id: CameraInfo}."""
    return _per_image(path, parse_camera_entry)


def load_scene_gt(path: str | Path) -> dict[int, list[GTInstance]]:
    """scene_gt.json -> {im_id: [GTInstance]} (list index = gt_id)."""
    return _per_image(path, parse_gt_list)


def load_scene_gt_info(path: str | Path) -> dict[int, list[GTInfo]]:
    """scene_gt_info.json -> {im_id: [GTInfo]}."""
    return _per_image(path, parse_gt_info_list)


# ---------------------------------------------------------------- writers


def save_camera_json(path: str | Path, camera: CameraInfo) -> None:
    """Write a dataset-level camera.json; needs ``camera.width``/``height`` and a K without skew."""
    if camera.width is None or camera.height is None:
        raise BopFormatError(f"{path}: camera.json needs 'width' and 'height' (CameraInfo.width/height are None)")
    K = camera.K
    check_finite(K, "K", str(path))
    write_json(path, {
        "cx": float(K[0, 2]), "cy": float(K[1, 2]), "depth_scale": float(camera.depth_scale),
        "fx": float(K[0, 0]), "fy": float(K[1, 1]), "height": int(camera.height), "width": int(camera.width),
    })


def save_scene_camera(path: str | Path, cameras: dict[int, CameraInfo]) -> None:
    """Write scene_camera.json from {im_id: CameraInfo} (width/height written when set)."""
    out = {}
    for im_id, cam in sorted(cameras.items()):
        where = f"{path}: image {im_id}"
        check_finite(cam.K, "cam_K", where)
        e: dict = {"cam_K": floats_list(cam.K), "depth_scale": float(cam.depth_scale)}
        if cam.R_w2c is not None and cam.t_w2c is not None:
            check_finite(cam.R_w2c, "cam_R_w2c", where)
            check_finite(cam.t_w2c, "cam_t_w2c", where)
            e["cam_R_w2c"] = floats_list(cam.R_w2c)
            e["cam_t_w2c"] = floats_list(cam.t_w2c)
        if cam.width is not None:
            e["width"] = int(cam.width)
        if cam.height is not None:
            e["height"] = int(cam.height)
        out[str(int(im_id))] = e
    write_json(path, out)


def save_scene_gt(path: str | Path, gts: dict[int, list[GTInstance]]) -> None:
    """Write scene_gt.json from {im_id: [GTInstance]}; NaN poses are refused."""
    out = {}
    for im_id, insts in sorted(gts.items()):
        entries = []
        for k, g in enumerate(insts):
            where = f"{path}: image {im_id}, instance {k}"
            check_finite(g.R, "cam_R_m2c", where)
            check_finite(g.t, "cam_t_m2c", where)
            entries.append({"cam_R_m2c": floats_list(g.R), "cam_t_m2c": floats_list(g.t), "obj_id": int(g.obj_id)})
        out[str(int(im_id))] = entries
    write_json(path, out)


def save_scene_gt_info(path: str | Path, infos: dict[int, list[GTInfo]]) -> None:
    """Write scene_gt_info.json from {im_id: [GTInfo]}."""
    out = {}
    for im_id, items in sorted(infos.items()):
        out[str(int(im_id))] = [
            {
                "bbox_obj": [int(v) for v in g.bbox_obj],
                "bbox_visib": [int(v) for v in g.bbox_visib],
                "px_count_all": int(g.px_count_all),
                "px_count_valid": int(g.px_count_valid),
                "px_count_visib": int(g.px_count_visib),
                "visib_fract": float(g.visib_fract),
            }
            for g in items
        ]
    write_json(path, out)


# the names before load_* / save_*, kept one release
write_camera_json = deprecated_alias(save_camera_json, "write_camera_json")
write_scene_camera = deprecated_alias(save_scene_camera, "write_scene_camera")
write_scene_gt = deprecated_alias(save_scene_gt, "write_scene_gt")
write_scene_gt_info = deprecated_alias(save_scene_gt_info, "write_scene_gt_info")
