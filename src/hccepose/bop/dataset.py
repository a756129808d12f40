"""Lazy access to a BOP dataset folder: DATASET/{camera.json, models/, SPLIT/SCENE/...}.

Nothing is read until asked for: listing scenes lists folders only; a scene's JSON files are parsed on
first use and cached (per file, and per image once converted to records).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from hccepose.bop import images
from hccepose.bop._util import as_float, as_int, get_field, int_key, read_json, require_dict, require_list
from hccepose.bop.errors import BopFormatError
from hccepose.bop.models_info import load_models_info
from hccepose.bop.scene_files import (
    CameraInfo,
    GTInfo,
    GTInstance,
    load_camera_json,
    parse_camera_entry,
    parse_gt_info_list,
    parse_gt_list,
)
from hccepose.bop.targets import TestTarget, load_test_targets
from hccepose.core.model_info import ModelInfo

RGB_DIRS = ("rgb", "gray")
RGB_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
DEPTH_EXTS = (".png", ".tif", ".tiff")


def image_filename(im_id: int, ext: str = ".png") -> str:
    """``{im_id:06d}{ext}``, the BOP name of an rgb/gray/depth image."""
    return f"{int(im_id):06d}{ext}"


def mask_filename(im_id: int, gt_id: int) -> str:
    """``{im_id:06d}_{gt_id:06d}.png``, the BOP name of a mask (gt_id = index in the image's scene_gt list)."""
    return f"{int(im_id):06d}_{int(gt_id):06d}.png"


class InstanceRef(NamedTuple):
    """One GT instance of a split: the gt_id-th entry of image im_id in scene scene_id."""

    scene_id: int
    im_id: int
    gt_id: int
    obj_id: int


class _LazyJson:
    """A per-image JSON file of a scene, read on first use; entries converted to records on demand."""

    def __init__(self, path: Path, parse: Any):
        self.path = path
        self._parse = parse
        self._raw: dict[int, Any] | None = None
        self._parsed: dict[int, Any] = {}

    @property
    def exists(self) -> bool:
        return self._raw is not None or self.path.is_file()

    @property
    def raw(self) -> dict[int, Any]:
        if self._raw is None:
            data = require_dict(read_json(self.path), str(self.path))
            self._raw = {int_key(k, str(self.path)): v for k, v in data.items()}
        return self._raw

    def ids(self) -> list[int]:
        return sorted(self.raw)

    def get(self, im_id: int) -> Any:
        im_id = int(im_id)
        if im_id not in self._parsed:
            raw = self.raw
            if im_id not in raw:
                raise BopFormatError(f"{self.path}: no entry for image {im_id}")
            self._parsed[im_id] = self._parse(raw[im_id], f"{self.path}: image {im_id}")
        return self._parsed[im_id]


class _DirIndex:
    """Cached listing of an image folder: file stem -> file name (refreshed once on a miss)."""

    def __init__(self, path: Path):
        self.path = path
        self._stems: dict[str, list[str]] | None = None

    def _scan(self) -> dict[str, list[str]]:
        stems: dict[str, list[str]] = {}
        if self.path.is_dir():
            for name in os.listdir(self.path):
                stem, ext = os.path.splitext(name)
                stems.setdefault(stem, []).append(name)
        return stems

    def find(self, stem: str, exts: tuple[str, ...]) -> Path | None:
        fresh = self._stems is None
        for _ in range(2):
            if self._stems is None:
                self._stems = self._scan()
            names = self._stems.get(stem, [])
            for ext in exts:
                for n in names:
                    if n[len(stem):].lower() == ext:
                        return self.path / n
            if fresh:
                break
            self._stems, fresh = None, True  # files may have been written since the listing: rescan once
        return None


def _camera_json_reader(path: Path) -> Callable[[], CameraInfo | None]:
    """A cached reader of a camera.json that may not exist (None then)."""
    cache: list[CameraInfo | None] = []

    def read() -> CameraInfo | None:
        if not cache:
            cache.append(load_camera_json(path) if path.is_file() else None)
        return cache[0]

    return read


class BopScene:
    """One scene folder ``SPLIT/{scene_id:06d}``; all files are read lazily and cached."""

    def __init__(self, path: str | Path, scene_id: int | None = None,
                 default_camera: Callable[[], CameraInfo | None] | None = None):
        self.path = Path(path)
        self.scene_id = int(self.path.name) if scene_id is None else int(scene_id)
        self._default_camera = default_camera  # the dataset's camera.json (image size when scene_camera has none)
        self._camera = _LazyJson(self.path / "scene_camera.json", parse_camera_entry)
        self._gt = _LazyJson(self.path / "scene_gt.json", parse_gt_list)
        self._gt_info = _LazyJson(self.path / "scene_gt_info.json", parse_gt_info_list)
        self._dirs: dict[str, _DirIndex] = {}

    def __repr__(self) -> str:
        return f"BopScene({str(self.path)!r})"

    @property
    def image_ids(self) -> list[int]:
        """Sorted image ids (from scene_camera.json, else scene_gt.json)."""
        if self._camera.exists:
            return self._camera.ids()
        if self._gt.exists:
            return self._gt.ids()
        raise BopFormatError(f"{self.path}: neither scene_camera.json nor scene_gt.json exists")

    @property
    def has_gt(self) -> bool:
        return self._gt.exists

    def camera(self, im_id: int) -> CameraInfo:
        return self._camera.get(im_id)

    def gt(self, im_id: int) -> list[GTInstance]:
        """GT instances of one image; list index = gt_id."""
        return self._gt.get(im_id)

    def gt_info(self, im_id: int) -> list[GTInfo]:
        """scene_gt_info entries of one image, checked to be exactly as many as its scene_gt.json entries."""
        infos = self._gt_info.get(im_id)
        if self._gt.exists:
            n_gt = len(self.gt(im_id))
            if len(infos) != n_gt:
                raise BopFormatError(f"{self._gt_info.path}: image {im_id}: {len(infos)} entries but "
                                     f"{self._gt.path.name} has {n_gt} (the files must list the same instances)")
        return infos

    def image_size(self, im_id: int) -> tuple[int, int] | None:
        """(width, height) the camera of ``im_id`` gives: scene_camera.json's, else the dataset's camera.json;
        None when neither says."""
        cam = self.camera(im_id) if self._camera.exists else None
        if cam is not None and cam.width is not None and cam.height is not None:
            return cam.width, cam.height
        default = self._default_camera() if self._default_camera is not None else None
        if default is not None and default.width is not None and default.height is not None:
            return default.width, default.height
        return None

    def _check_size(self, im_id: int, path: Path, img: np.ndarray) -> np.ndarray:
        size = self.image_size(im_id)
        if size is not None and (img.shape[1], img.shape[0]) != size:
            raise BopFormatError(f"{path}: image is {img.shape[1]}x{img.shape[0]} but its camera says "
                                 f"{size[0]}x{size[1]} (K would not match the pixels)")
        return img

    # --------------------------------------------------------------- paths

    def _dir(self, name: str) -> _DirIndex:
        if name not in self._dirs:
            self._dirs[name] = _DirIndex(self.path / name)
        return self._dirs[name]

    def rgb_path(self, im_id: int) -> Path:
        """The existing colour image of ``im_id``: rgb/ (else gray/) with .png/.jpg/.jpeg/.tif."""
        stem = f"{int(im_id):06d}"
        for d in RGB_DIRS:
            p = self._dir(d).find(stem, RGB_EXTS)
            if p is not None:
                return p
        raise BopFormatError(f"{self.path}: image {im_id} has no file rgb/{stem}.* or gray/{stem}.* "
                             f"(extensions {', '.join(RGB_EXTS)})")

    def depth_path(self, im_id: int) -> Path:
        stem = f"{int(im_id):06d}"
        p = self._dir("depth").find(stem, DEPTH_EXTS)
        if p is None:
            raise BopFormatError(f"{self.path}: image {im_id} has no depth file depth/{stem}.png")
        return p

    def mask_path(self, im_id: int, gt_id: int) -> Path:
        return self.path / "mask" / mask_filename(im_id, gt_id)

    def mask_visib_path(self, im_id: int, gt_id: int) -> Path:
        return self.path / "mask_visib" / mask_filename(im_id, gt_id)

    # --------------------------------------------------------------- readers

    def read_rgb(self, im_id: int) -> np.ndarray:
        """RGB uint8 (H, W, 3); gray images come back as 3 equal channels."""
        path = self.rgb_path(im_id)
        return self._check_size(im_id, path, images.read_rgb(path))

    def read_depth(self, im_id: int) -> np.ndarray:
        """float32 depth in mm (png value x the image's depth_scale)."""
        path = self.depth_path(im_id)
        return self._check_size(im_id, path, images.read_depth(path, self.camera(im_id).depth_scale))

    def read_mask(self, im_id: int, gt_id: int) -> np.ndarray:
        return images.read_mask(self.mask_path(im_id, gt_id))

    def read_mask_visib(self, im_id: int, gt_id: int) -> np.ndarray:
        return images.read_mask(self.mask_visib_path(im_id, gt_id))

    # --------------------------------------------------------------- fast index

    def instances(self, obj_id: int | None = None, min_visib_fract: float = 0.0) -> Iterator[InstanceRef]:
        """GT instances of this scene (image order, then gt_id); ``visib_fract >= min_visib_fract`` when > 0.

        Reads only obj_id (and visib_fract) from the raw JSON, without building pose records.
        """
        gt_raw = self._gt.raw
        info_raw = self._gt_info.raw if min_visib_fract > 0 else None
        scene_id = self.scene_id
        for im_id in sorted(gt_raw):
            entries = gt_raw[im_id]
            infos = None
            if type(entries) is not list:
                require_list(entries, f"{self._gt.path}: image {im_id}")
            if info_raw is not None:
                infos = info_raw.get(im_id)
                if infos is None:
                    raise BopFormatError(f"{self._gt_info.path}: no entry for image {im_id}")
                if type(infos) is not list or len(infos) != len(entries):
                    iw = f"{self._gt_info.path}: image {im_id}"
                    n = len(require_list(infos, iw))
                    raise BopFormatError(f"{iw}: {n} entries but scene_gt.json has {len(entries)}")
            for gt_id, e in enumerate(entries):
                try:
                    oid = e["obj_id"]
                except (KeyError, TypeError):
                    oid = get_field(e, "obj_id", f"{self._gt.path}: image {im_id}, instance {gt_id}")
                if type(oid) is not int:
                    oid = as_int(oid, "obj_id", f"{self._gt.path}: image {im_id}, instance {gt_id}")
                if obj_id is not None and oid != obj_id:
                    continue
                if infos is not None:
                    try:
                        vf = infos[gt_id]["visib_fract"]
                    except (KeyError, TypeError):
                        vf = get_field(infos[gt_id], "visib_fract", f"{self._gt_info.path}: image {im_id}, "
                                                                     f"instance {gt_id}")
                    if type(vf) is not float:
                        vf = as_float(vf, "visib_fract", f"{self._gt_info.path}: image {im_id}, instance {gt_id}")
                    if not vf >= min_visib_fract:
                        continue
                yield InstanceRef(scene_id, im_id, gt_id, oid)


class BopSplit:
    """A split folder (``train_pbr``, ``test``, ``test_primesense``, ...) holding ``{scene_id:06d}`` scenes."""

    def __init__(self, path: str | Path, default_camera: Callable[[], CameraInfo | None] | None = None):
        self.path = Path(path)
        if not self.path.is_dir():
            raise BopFormatError(f"{self.path}: split folder not found")
        self._scenes: dict[int, BopScene] = {}
        self._default_camera = default_camera or _camera_json_reader(self.path.parent / "camera.json")

    def __repr__(self) -> str:
        return f"BopSplit({str(self.path)!r})"

    @property
    def name(self) -> str:
        """The folder name, e.g. ``test_primesense``."""
        return self.path.name

    @property
    def split(self) -> str:
        """``test`` of ``test_primesense``."""
        return self.name.split("_", 1)[0]

    @property
    def split_type(self) -> str | None:
        """``primesense`` of ``test_primesense`` (None without a type)."""
        parts = self.name.split("_", 1)
        return parts[1] if len(parts) == 2 else None

    @cached_property
    def scene_ids(self) -> list[int]:
        """Sorted ids of the scene folders (names made of digits); reads no JSON."""
        with os.scandir(self.path) as it:
            return sorted(int(e.name) for e in it if e.name.isdigit() and e.is_dir())

    def scene(self, scene_id: int) -> BopScene:
        scene_id = int(scene_id)
        if scene_id not in self._scenes:
            path = self.path / f"{scene_id:06d}"
            if not path.is_dir():
                raise BopFormatError(f"{self.path}: no scene folder {scene_id:06d}")
            self._scenes[scene_id] = BopScene(path, scene_id, self._default_camera)
        return self._scenes[scene_id]

    def scenes(self) -> Iterator[BopScene]:
        for sid in self.scene_ids:
            yield self.scene(sid)

    def instances(self, obj_id: int | None = None, min_visib_fract: float = 0.0) -> Iterator[InstanceRef]:
        """All GT instances of the split, in (scene, image, gt_id) order; optional object and visibility filter."""
        for scene in self.scenes():
            yield from scene.instances(obj_id=obj_id, min_visib_fract=min_visib_fract)


class BopDataset:
    """A BOP dataset root: ``camera.json``, ``models/``, ``models_eval/``, splits, test targets."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not self.root.is_dir():
            raise BopFormatError(f"{self.root}: dataset folder not found")
        self._splits: dict[str, BopSplit] = {}

    def __repr__(self) -> str:
        return f"BopDataset({str(self.root)!r})"

    @property
    def models_dir(self) -> Path:
        return self.root / "models"

    @property
    def models_eval_dir(self) -> Path:
        return self.root / "models_eval"

    @cached_property
    def models_info(self) -> dict[int, ModelInfo]:
        """models/models_info.json, read on first access."""
        return load_models_info(self.models_dir / "models_info.json")

    def model_path(self, obj_id: int, eval: bool = False) -> Path:
        """``models[_eval]/obj_{obj_id:06d}.ply`` (not checked for existence)."""
        return (self.models_eval_dir if eval else self.models_dir) / f"obj_{int(obj_id):06d}.ply"

    @property
    def camera_path(self) -> Path:
        return self.root / "camera.json"

    @cached_property
    def camera(self) -> CameraInfo:
        """The dataset-level camera.json, read on first access."""
        return load_camera_json(self.camera_path)

    @cached_property
    def test_targets(self) -> list[TestTarget]:
        """test_targets_bop19.json, read on first access."""
        return load_test_targets(self.root / "test_targets_bop19.json")

    def _camera_or_none(self) -> CameraInfo | None:
        """camera.json when the dataset has one, else None."""
        return self.camera if self.camera_path.is_file() else None

    @property
    def split_names(self) -> list[str]:
        """Sub-folders holding at least one scene folder (e.g. ``test``, ``train_pbr``)."""
        out = []
        for e in sorted(os.scandir(self.root), key=lambda e: e.name):
            if e.is_dir() and e.name not in ("models", "models_eval") and any(
                s.name.isdigit() and s.is_dir() for s in os.scandir(e.path)
            ):
                out.append(e.name)
        return out

    def split(self, name: str) -> BopSplit:
        if name not in self._splits:
            self._splits[name] = BopSplit(self.root / name, self._camera_or_none)
        return self._splits[name]

