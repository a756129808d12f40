"""Lazy access to a BOP dataset folder: DATASET/{camera[_CAMTYPE].json, models/, SPLIT/SCENE/...}.

Nothing is read until asked for: listing scenes lists folders only; a scene's JSON files are parsed on
first use and cached (per file, and per image once converted to records).

Layouts (the BOP format doc, bop_toolkit ``dataset_params.py``): scene folders ``{scene_id:06d}``, and in the
onboarding splits of the H3 datasets ``onboarding_static/obj_{obj_id:06d}_{up|down}`` and
``onboarding_dynamic/obj_{obj_id:06d}``. A multi-sensor scene (HOT3D, the industrial sets) carries one set of
files per camera type CAM: ``scene_camera_CAM.json``, ``scene_gt_CAM.json``, ``scene_gt_info_CAM.json``,
``scene_gt_coco_CAM.json``, ``mask_CAM/``, ``mask_visib_CAM/``, ``depth_CAM/`` and images in ``rgb_CAM/`` or
``gray_CAM/`` (the industrial sets, CAM a sensor) or ``CAM/`` itself (HOT3D, CAM a modality: rgb, gray1, gray2).
"""

from __future__ import annotations

import os
import re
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
from hccepose.bop.targets import ImageTarget, TestTarget, load_image_targets, load_test_targets
from hccepose.core.io import check_split_complete
from hccepose.core.model_info import ModelInfo

RGB_DIRS = ("rgb", "gray")
RGB_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
DEPTH_EXTS = (".png", ".tif", ".tiff")
#: onboarding folder names of the H3 datasets: obj_{obj_id:06d} (dynamic) and obj_{obj_id:06d}_{side} (static)
ONBOARDING_FOLDER = re.compile(r"obj_(\d+)(?:_([a-z]+))?")
_CAM_FILE = re.compile(r"scene_camera_(.+)\.json")


def cam_suffix(cam: str | None) -> str:
    """``_CAM`` of the multi-sensor file names (``scene_gt_CAM.json``), ``''`` for the classic layout."""
    return f"_{cam}" if cam else ""


def scene_folder_id(name: str) -> int | None:
    """The id a scene folder name gives: ``000048`` -> 48, ``obj_000005_up`` -> 5 (the object); else None."""
    if name.isdigit():
        return int(name)
    m = ONBOARDING_FOLDER.fullmatch(name)
    return int(m.group(1)) if m else None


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
    """A cached reader of a camera.json that may not exist (None then). The ``camera_CAMTYPE.json`` files
    (T-LESS, HB, YCB-V) describe a sensor for rendering, not a split's images (T-LESS's 400x400 training crops
    differ from camera_primesense.json's 720x540), so they are not taken as a split's default camera."""
    cache: list[CameraInfo | None] = []

    def read() -> CameraInfo | None:
        if not cache:
            cache.append(load_camera_json(path) if path.is_file() else None)
        return cache[0]

    return read


class BopScene:
    """One scene folder ``SPLIT/{scene_id:06d}`` (or an onboarding folder ``obj_{obj_id:06d}[_side]``, whose
    scene_id is the object id); ``cam`` picks one camera type's files of a multi-sensor scene. All files are read
    lazily and cached."""

    def __init__(self, path: str | Path, scene_id: int | None = None,
                 default_camera: Callable[[], CameraInfo | None] | None = None, cam: str | None = None):
        self.path = Path(path)
        folder_id = scene_folder_id(self.path.name)
        if scene_id is None and folder_id is None:
            raise BopFormatError(f"{self.path}: not a scene folder name "
                                 f"({{scene_id:06d}} or obj_{{obj_id:06d}}[_side])")
        self.scene_id = int(folder_id if scene_id is None else scene_id)
        self.cam = cam or None
        self._default_camera = default_camera  # the dataset's camera.json (image size when scene_camera has none)
        sfx = cam_suffix(self.cam)
        self._camera = _LazyJson(self.path / f"scene_camera{sfx}.json", parse_camera_entry)
        self._gt = _LazyJson(self.path / f"scene_gt{sfx}.json", parse_gt_list)
        self._gt_info = _LazyJson(self.path / f"scene_gt_info{sfx}.json", parse_gt_info_list)
        self._dirs: dict[str, _DirIndex] = {}

    def __repr__(self) -> str:
        return f"BopScene({str(self.path)!r}" + (f", cam={self.cam!r})" if self.cam else ")")

    @property
    def name(self) -> str:
        """The folder name (``000002``, ``obj_000001_up``)."""
        return self.path.name

    @property
    def cams(self) -> list[str | None]:
        """The camera types this folder has files for: None for ``scene_camera.json``, CAM for each
        ``scene_camera_CAM.json`` (sorted, None first)."""
        names = os.listdir(self.path) if self.path.is_dir() else []
        found = sorted(m.group(1) for n in names if (m := _CAM_FILE.fullmatch(n)))
        return ([None] if "scene_camera.json" in names else []) + found  # type: ignore[list-item]

    def with_cam(self, cam: str | None) -> BopScene:
        """The same folder read through camera type ``cam``'s files."""
        return BopScene(self.path, self.scene_id, self._default_camera, cam)

    @property
    def camera_path(self) -> Path:
        return self._camera.path

    @property
    def gt_path(self) -> Path:
        return self._gt.path

    @property
    def gt_info_path(self) -> Path:
        return self._gt_info.path

    @property
    def gt_coco_path(self) -> Path:
        """``scene_gt_coco[_CAM].json`` (not checked for existence)."""
        return self.path / f"scene_gt_coco{cam_suffix(self.cam)}.json"

    @property
    def has_gt_info(self) -> bool:
        return self._gt_info.exists

    @property
    def rgb_dirs(self) -> tuple[str, ...]:
        """Image folders searched, in order: rgb/, gray/ (classic); rgb_CAM/, gray_CAM/, CAM/ (multi-sensor)."""
        return (f"rgb_{self.cam}", f"gray_{self.cam}", self.cam) if self.cam else RGB_DIRS

    def dir_name(self, kind: str) -> str:
        """The folder of ``kind`` (depth, mask, mask_visib) for this camera type."""
        return kind + cam_suffix(self.cam)

    @property
    def image_ids(self) -> list[int]:
        """Sorted image ids (from scene_camera[_CAM].json, else scene_gt[_CAM].json)."""
        if self._camera.exists:
            return self._camera.ids()
        if self._gt.exists:
            return self._gt.ids()
        others = [c for c in self.cams if c != self.cam]
        hint = (f" (it has the files of camera type(s) {', '.join(str(c) for c in others)}: choose one)"
                if others else "")
        raise BopFormatError(f"{self.path}: neither {self._camera.path.name} nor {self._gt.path.name} exists{hint}")

    @property
    def has_gt(self) -> bool:
        return self._gt.exists

    @property
    def gt_image_ids(self) -> list[int]:
        """Sorted image ids of scene_gt[_CAM].json."""
        return self._gt.ids()

    @property
    def gt_info_image_ids(self) -> list[int]:
        """Sorted image ids of scene_gt_info[_CAM].json."""
        return self._gt_info.ids()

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
        """The existing colour image of ``im_id``: rgb/ (else gray/) with .png/.jpg/.jpeg/.tif (for a camera
        type CAM: rgb_CAM/, gray_CAM/, CAM/)."""
        stem = f"{int(im_id):06d}"
        for d in self.rgb_dirs:
            p = self._dir(d).find(stem, RGB_EXTS)
            if p is not None:
                return p
        tried = " or ".join(f"{d}/{stem}.*" for d in self.rgb_dirs)
        raise BopFormatError(f"{self.path}: image {im_id} has no file {tried} (extensions {', '.join(RGB_EXTS)})")

    def depth_path(self, im_id: int) -> Path:
        stem = f"{int(im_id):06d}"
        d = self.dir_name("depth")
        p = self._dir(d).find(stem, DEPTH_EXTS)
        if p is None:
            raise BopFormatError(f"{self.path}: image {im_id} has no depth file {d}/{stem}.png")
        return p

    def mask_path(self, im_id: int, gt_id: int) -> Path:
        return self.path / self.dir_name("mask") / mask_filename(im_id, gt_id)

    def mask_visib_path(self, im_id: int, gt_id: int) -> Path:
        return self.path / self.dir_name("mask_visib") / mask_filename(im_id, gt_id)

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
    """A split folder (``train_pbr``, ``test``, ``test_primesense``, ``onboarding_static``, ...) holding
    ``{scene_id:06d}`` scenes (or ``obj_{obj_id:06d}[_side]`` onboarding folders); ``cam`` picks one camera
    type's files in a multi-sensor split."""

    def __init__(self, path: str | Path, default_camera: Callable[[], CameraInfo | None] | None = None,
                 cam: str | None = None):
        self.path = Path(path)
        if not self.path.is_dir():
            raise BopFormatError(f"{self.path}: split folder not found")
        self.cam = cam or None
        self._scenes: dict[int, BopScene] = {}
        self._default_camera = default_camera or (
            _camera_json_reader(self.path.parent / "camera.json") if self.cam is None else (lambda: None))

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

    @cached_property
    def onboarding_names(self) -> list[str]:
        """Sorted names of the onboarding folders (``obj_000001_up``, ``obj_000001``) of this split."""
        with os.scandir(self.path) as it:
            return sorted(e.name for e in it if ONBOARDING_FOLDER.fullmatch(e.name) and e.is_dir())

    @property
    def is_onboarding(self) -> bool:
        """An H3 onboarding split (``onboarding_static`` / ``onboarding_dynamic``)."""
        return self.name.startswith("onboarding")

    def scene(self, scene_id: int) -> BopScene:
        scene_id = int(scene_id)
        if scene_id not in self._scenes:
            path = self.path / f"{scene_id:06d}"
            if not path.is_dir():
                raise BopFormatError(f"{self.path}: no scene folder {scene_id:06d}")
            self._scenes[scene_id] = BopScene(path, scene_id, self._default_camera, self.cam)
        return self._scenes[scene_id]

    def scene_by_name(self, name: str) -> BopScene:
        """A scene or onboarding folder by its name (``000002``, ``obj_000001_up``)."""
        if name.isdigit():
            return self.scene(int(name))
        path = self.path / name
        if not (ONBOARDING_FOLDER.fullmatch(name) and path.is_dir()):
            raise BopFormatError(f"{self.path}: no scene folder {name}")
        return BopScene(path, None, self._default_camera, self.cam)

    def scenes(self) -> Iterator[BopScene]:
        """The numbered scenes, then the onboarding folders (an onboarding folder's scene_id is its object id:
        the _up and _down folders of one object share it)."""
        for sid in self.scene_ids:
            yield self.scene(sid)
        for name in self.onboarding_names:
            yield self.scene_by_name(name)

    @cached_property
    def cams(self) -> list[str | None]:
        """The camera types any scene of the split has files for (None: the classic files), None first."""
        found: set[str | None] = set()
        for scene in self.scenes():
            found.update(scene.cams)
        return sorted(found, key=lambda c: (c is not None, c or ""))

    def instances(self, obj_id: int | None = None, min_visib_fract: float = 0.0) -> Iterator[InstanceRef]:
        """All GT instances of the split, in (scene, image, gt_id) order; optional object and visibility filter."""
        for scene in self.scenes():
            yield from scene.instances(obj_id=obj_id, min_visib_fract=min_visib_fract)


class BopDataset:
    """A BOP dataset root: ``camera.json``, ``models/``, ``models_eval/``, splits, test targets."""

    def __init__(self, root: str | Path, require_complete: bool = True):
        self.root = Path(root)
        if not self.root.is_dir():
            raise BopFormatError(f"{self.root}: dataset folder not found")
        self._splits: dict[tuple[str, str | None], BopSplit] = {}
        self.require_complete = require_complete  # refuse a split hccepose started and did not finish

    def __repr__(self) -> str:
        return f"BopDataset({str(self.root)!r})"

    @property
    def models_dir(self) -> Path:
        """``models/``; T-LESS ships ``models_cad/`` instead, used when ``models/`` is absent."""
        plain, cad = self.root / "models", self.root / "models_cad"
        return cad if not plain.is_dir() and cad.is_dir() else plain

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

    @cached_property
    def image_targets(self) -> list[ImageTarget]:
        """test_targets_bop24.json (the 6D detection task's test images), read on first access."""
        return load_image_targets(self.root / "test_targets_bop24.json")

    @property
    def split_names(self) -> list[str]:
        """Sub-folders holding at least one scene or onboarding folder (e.g. ``test``, ``train_pbr``,
        ``onboarding_static``); ``models*`` folders are not splits."""
        out = []
        for e in sorted(os.scandir(self.root), key=lambda e: e.name):
            if e.is_dir() and not e.name.startswith("models") and any(
                scene_folder_id(s.name) is not None and s.is_dir() for s in os.scandir(e.path)
            ):
                out.append(e.name)
        return out

    def split(self, name: str, cam: str | None = None) -> BopSplit:
        """Split folder ``name``; ``cam`` picks one camera type's files of a multi-sensor split (whose images
        camera.json, when there is one, does not describe: it is the default camera of the classic files only)."""
        key = (name, cam or None)
        if key not in self._splits:
            if self.require_complete:
                check_split_complete(self.root / name)
            reader = self._camera_or_none if cam is None else (lambda: None)
            self._splits[key] = BopSplit(self.root / name, reader, cam)
        return self._splits[key]

    def _camera_or_none(self) -> CameraInfo | None:
        """camera.json when the dataset has one, else None."""
        return self.camera if self.camera_path.is_file() else None

