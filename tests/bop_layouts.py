"""Miniature copies of the BOP datasets' folder layouts, written by the tests (a fixture, not library code).

Each ``DatasetSpec`` reproduces one dataset's layout and quirks with the facts of the BOP format doc
(``docs/bop_datasets_format.md``) and the bop_toolkit's ``dataset_params.py``: split folder names, scene-id
ranges (first and last scene of each split), object ids, image sizes, rgb/gray folders and file types, the
camera file names (``camera_primesense.json``, ``camera_uw.json``), the depth scale, private test GT (HB and
ITODD test splits carry no scene_gt files), the H3 onboarding folders and the multi-sensor file sets (HOT3D: one
set per modality, images in ``rgb/``, ``gray1/``, ``gray2/``; XYZ-IBD: one set per sensor, images in
``gray_xyz/``, ``rgb_realsense/``). Two images per scene, three instances per image: one in front, one mostly
hidden behind it in the second image (visib_fract < 0.1), one cut by the image border; masks are rectangles
and scene_gt_info is computed from them exactly as the BOP definitions say.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from hccepose.bop import (
    CameraInfo,
    GTInfo,
    GTInstance,
    TestTarget,
    mask_to_rle,
    save_camera_json,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
    save_test_targets,
)
from hccepose.bop.coco_gt import COCO_IGNORE_BELOW, CocoAnnotation, CocoImage, SceneGtCoco, save_scene_gt_coco
from hccepose.bop.dataset import image_filename, mask_filename
from hccepose.bop.models_dir import save_models_dir
from hccepose.bop.targets import ImageTarget, save_image_targets
from hccepose.mesh import Mesh

#: the image ids of every fixture scene (sparse, as in LM-O's test scene)
IM_IDS = (0, 3)
#: depth of every pixel of the fixture depth images (mm)
DEPTH_MM = 800.0


@dataclass(frozen=True)
class CamSpec:
    """One camera type's files in a scene: ``cam`` None for the classic files, else the ``_CAM`` suffix."""

    cam: str | None
    image_dir: str  # rgb, gray, rgb_realsense, gray1, ...
    size: tuple[int, int]  # (width, height)
    ext: str = ".png"
    depth_ext: str | None = ".png"  # None: no depth images


@dataclass(frozen=True)
class SplitSpec:
    """A split folder: its scene folders (id or onboarding name) and each one's camera types."""

    name: str
    scenes: tuple[int | str, ...]
    cams: tuple[CamSpec, ...]
    depth_scale: float = 1.0
    gt: bool = True  # False: private GT (no scene_gt / scene_gt_info / masks)
    cams_by_scene: dict[int, tuple[CamSpec, ...]] = field(default_factory=dict)  # HOT3D: Aria vs Quest3 scenes

    def scene_cams(self, scene: int | str) -> tuple[CamSpec, ...]:
        return self.cams_by_scene.get(scene, self.cams) if isinstance(scene, int) else self.cams


@dataclass(frozen=True)
class DatasetSpec:
    name: str
    obj_ids: tuple[int, ...]
    splits: tuple[SplitSpec, ...]
    camera_files: tuple[str, ...] = ("camera.json",)
    models_dir: str = "models"
    targets_bop19: bool = True
    targets_bop24: bool = True


def _classic(name: str, scenes: tuple[int | str, ...], size: tuple[int, int], *, image_dir: str = "rgb",
             ext: str | None = None, depth_ext: str | None = ".png", depth_scale: float = 1.0,
             gt: bool = True) -> SplitSpec:
    ext = ext or (".jpg" if name.endswith("_pbr") else ".png")  # PBR renders are jpg (dataset_params.py)
    return SplitSpec(name, scenes, (CamSpec(None, image_dir, size, ext, depth_ext),), depth_scale, gt)


VGA = (640, 480)
PBR = tuple(range(50))[::49]  # train_pbr scenes 0 ... 49: the first and the last

#: the core BOP-Classic datasets and the H3 ones, facts from dataset_params.py
DATASETS: dict[str, DatasetSpec] = {
    "lmo": DatasetSpec("lmo", (1, 5, 6, 8, 9, 10, 11, 12), (
        _classic("test", (2,), VGA), _classic("train_pbr", PBR, VGA))),
    "tless": DatasetSpec("tless", tuple(range(1, 31)), (
        _classic("test_primesense", (1, 20), (720, 540), depth_scale=0.1),
        _classic("train_primesense", (1, 30), (400, 400), depth_scale=0.1),
        _classic("train_pbr", PBR, (720, 540), depth_scale=0.1)),
        camera_files=("camera_primesense.json",), models_dir="models_cad"),
    "tudl": DatasetSpec("tudl", (1, 2, 3), (_classic("test", (1, 3), VGA), _classic("train_pbr", PBR, VGA))),
    "icbin": DatasetSpec("icbin", (1, 2), (_classic("test", (1, 3), VGA), _classic("train_pbr", PBR, VGA))),
    "itodd": DatasetSpec("itodd", tuple(range(1, 29)), (
        _classic("test", (1,), (1280, 960), image_dir="gray", ext=".tif", depth_ext=".tif", gt=False),
        _classic("val", (1,), (1280, 960), image_dir="gray", ext=".tif", depth_ext=".tif"),
        _classic("train_pbr", PBR, (1280, 960)))),
    "hb": DatasetSpec("hb", tuple(range(1, 34)), (
        _classic("test_primesense", (3, 5, 13), VGA, gt=False),
        _classic("val_primesense", (3, 13), VGA),
        _classic("train_pbr", PBR, VGA)), camera_files=("camera_primesense.json", "camera_kinect.json")),
    "ycbv": DatasetSpec("ycbv", tuple(range(1, 22)), (
        _classic("test", (48, 59), VGA, depth_scale=0.1),
        _classic("train_real", (0, 91), VGA, depth_scale=0.1),
        _classic("train_pbr", PBR, VGA, depth_scale=0.1)), camera_files=("camera_uw.json", "camera_cmu.json")),
    "hopev2": DatasetSpec("hopev2", tuple(range(1, 29)), (
        _classic("test", (1, 47), (1920, 1080)), _classic("val", (10,), (1920, 1080)),
        _classic("onboarding_static", ("obj_000001_up", "obj_000001_down"), (1920, 1080)),
        _classic("onboarding_dynamic", ("obj_000001",), (1920, 1080))), targets_bop19=False),
    "handal": DatasetSpec("handal", tuple(range(1, 41)), (
        _classic("test", (11, 71), (1920, 1440)), _classic("val", (10,), (1920, 1440)),
        _classic("onboarding_static", ("obj_000001_up", "obj_000001_down"), (1920, 1440))), targets_bop19=False),
    "hot3d": DatasetSpec("hot3d", tuple(range(1, 34)), (
        SplitSpec("train", (0, 1849), (), cams_by_scene={
            0: (CamSpec("gray1", "gray1", (1280, 1024), ".jpg", None),
                CamSpec("gray2", "gray2", (1280, 1024), ".jpg", None)),
            1849: (CamSpec("rgb", "rgb", (1408, 1408), ".jpg", None),
                   CamSpec("gray1", "gray1", (640, 480), ".jpg", None),
                   CamSpec("gray2", "gray2", (640, 480), ".jpg", None))}),
        SplitSpec("test", (1288, 3365), (), gt=False, cams_by_scene={
            1288: (CamSpec("gray1", "gray1", (1280, 1024), ".jpg", None),),
            3365: (CamSpec("rgb", "rgb", (1408, 1408), ".jpg", None),)})),
        camera_files=(), targets_bop19=False),
    "xyzibd": DatasetSpec("xyzibd", (1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17), (
        SplitSpec("val", (0, 70), (CamSpec("xyz", "gray_xyz", (1440, 1080)),
                                   CamSpec("realsense", "rgb_realsense", (1280, 720)))),
        _classic("train_pbr", (0, 50), (1440, 1080))), camera_files=("camera_xyz.json",), targets_bop19=False),
}


def _imwrite(path: Path, img: np.ndarray) -> None:
    """Images are written with OpenCV directly (not through the library's writers, so that the readers are
    tested on files they did not make)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img), path


def _box_mesh() -> Mesh:
    v = np.array([[x, y, z] for x in (-20.0, 20.0) for y in (-15.0, 15.0) for z in (-10.0, 10.0)])
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.int64)
    return Mesh(vertices=v, faces=f, vertex_colors=None, uv=None, texture=None, name="box")


def _rects(size: tuple[int, int], k: int) -> list[tuple[int, int, int, int]]:
    """Silhouette rectangles (x0, y0, x1, y1), drawn back to front... listed front first: A in front; B beside
    A (image 0) or almost hidden behind it (image 1); C cut by the bottom-right image border."""
    w, h = size
    a = (int(0.2 * w), int(0.2 * h), int(0.5 * w), int(0.6 * h))
    b = (int(0.45 * w), int(0.3 * h), int(0.8 * w), int(0.7 * h)) if k == 0 else \
        (int(0.22 * w), int(0.22 * h), int(0.52 * w), int(0.58 * h))
    c = (int(0.85 * w), int(0.8 * h), int(1.2 * w), int(1.15 * h))
    return [a, b, c]


def _image_gt(spec: DatasetSpec, size: tuple[int, int], k: int, obj_id: int | None
              ) -> tuple[list[GTInstance], list[GTInfo], list[np.ndarray], list[np.ndarray]]:
    """GT, gt_info, full and visible masks of image ``k`` (object ``obj_id`` alone for an onboarding folder)."""
    w, h = size
    rects = _rects(size, k)[:1] if obj_id is not None else _rects(size, k)
    ids = [obj_id] if obj_id is not None else [spec.obj_ids[0], spec.obj_ids[1 % len(spec.obj_ids)],
                                                spec.obj_ids[-1]]
    taken = np.zeros((h, w), bool)
    gts, infos, masks, visib = [], [], [], []
    for gt_id, ((x0, y0, x1, y1), oid) in enumerate(zip(rects, ids)):
        full = np.zeros((h, w), bool)
        full[y0:y1, x0:x1] = True
        vis = full & ~taken
        taken |= full
        ys, xs = np.nonzero(vis)
        bbox_visib = (int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())) \
            if xs.size else (-1, -1, -1, -1)
        all_px = (x1 - x0) * (y1 - y0)  # the whole silhouette, also outside the image
        infos.append(GTInfo(bbox_obj=(x0, y0, x1 - 1 - x0, y1 - 1 - y0), bbox_visib=bbox_visib,
                            px_count_all=all_px, px_count_valid=int(full.sum()), px_count_visib=int(vis.sum()),
                            visib_fract=float(vis.sum()) / all_px))
        angle = 0.3 * (gt_id + 1) + k
        R = np.array([[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0, 0, 1]])
        gts.append(GTInstance(obj_id=oid, R=R, t=np.array([10.0 * gt_id, -5.0, DEPTH_MM + 50 * gt_id])))
        masks.append(full)
        visib.append(vis)
    return gts, infos, masks, visib


def _write_scene(spec: DatasetSpec, split: SplitSpec, scene: int | str, folder: Path
                 ) -> dict[int, list[tuple[int, float]]]:
    """Write one scene folder (every camera type); returns {im_id: [(obj_id, visib_fract)]} of its first."""
    obj_id = int(str(scene).split("_")[1]) if isinstance(scene, str) else None
    found: dict[int, list[tuple[int, float]]] = {}
    for cam in split.scene_cams(scene):
        sfx = f"_{cam.cam}" if cam.cam else ""
        w, h = cam.size
        K = np.array([[float(w), 0.0, w / 2 - 0.5], [0.0, float(w), h / 2 - 0.5], [0.0, 0.0, 1.0]])
        cameras, gts, infos = {}, {}, {}
        coco = SceneGtCoco(category_ids=list(spec.obj_ids))
        for k, im_id in enumerate(IM_IDS):
            cameras[im_id] = CameraInfo(K=K, depth_scale=split.depth_scale)
            gray = cam.image_dir.startswith("gray")
            _imwrite(folder / cam.image_dir / image_filename(im_id, cam.ext),
                     np.full((h, w) if gray else (h, w, 3), 90 + 40 * k, np.uint8))
            if cam.depth_ext is not None:  # 16-bit PNG (ITODD: TIFF) of depth_mm / depth_scale
                _imwrite(folder / f"depth{sfx}" / image_filename(im_id, cam.depth_ext),
                         np.full((h, w), round(DEPTH_MM / split.depth_scale), np.uint16))
            g, info, masks, visib = _image_gt(spec, cam.size, k, obj_id)
            gts[im_id], infos[im_id] = g, info
            if cam is split.scene_cams(scene)[0]:
                found[im_id] = [(x.obj_id, i.visib_fract) for x, i in zip(g, info)]
            if not split.gt:
                continue
            coco.images[im_id] = CocoImage(im_id, w, h, f"{cam.image_dir}/{image_filename(im_id, cam.ext)}")
            for gt_id, (x, i, m, v) in enumerate(zip(g, info, masks, visib)):
                _imwrite(folder / f"mask{sfx}" / mask_filename(im_id, gt_id), m.astype(np.uint8) * 255)
                _imwrite(folder / f"mask_visib{sfx}" / mask_filename(im_id, gt_id), v.astype(np.uint8) * 255)
                if v.any():  # the amodal box: the full silhouette inside the image
                    x0, y0, bw, bh = i.bbox_obj
                    x1, y1 = min(x0 + bw + 1, w), min(y0 + bh + 1, h)
                    box = (float(x0), float(y0), float(x1 - x0), float(y1 - y0))
                    coco.annotations.setdefault(im_id, []).append(CocoAnnotation(
                        id=len(coco.annotations) * 10 + gt_id, image_id=im_id, category_id=x.obj_id, bbox=box,
                        area=float(v.sum()), ignore=i.visib_fract < COCO_IGNORE_BELOW, segmentation=mask_to_rle(v)))
        save_scene_camera(folder / f"scene_camera{sfx}.json", cameras)
        if split.gt:
            save_scene_gt(folder / f"scene_gt{sfx}.json", gts)
            save_scene_gt_info(folder / f"scene_gt_info{sfx}.json", infos)
            save_scene_gt_coco(folder / f"scene_gt_coco{sfx}.json", coco)
    return found


_SHARED: dict[str, Path] = {}


def shared_layout(name: str) -> Path:
    """The layout of ``name``, written once per test process into a temporary folder removed at exit (read it,
    or copy it before planting a fault)."""
    if name not in _SHARED:
        if not _SHARED:
            root = Path(tempfile.mkdtemp(prefix="hccepose-layouts-"))
            atexit.register(shutil.rmtree, root, True)
            _SHARED["_root"] = root
        _SHARED[name] = write_layout(_SHARED["_root"], name)
    return _SHARED[name]


def write_layout(root: str | Path, name: str) -> Path:
    """Write the miniature of dataset ``name`` (a key of DATASETS) under ``root/name``; returns its folder."""
    spec = DATASETS[name]
    root = Path(root) / name
    mesh = _box_mesh()
    save_models_dir(root / spec.models_dir, {i: mesh for i in spec.obj_ids})
    save_models_dir(root / "models_eval", {i: mesh for i in spec.obj_ids})
    first = next(c for sp in spec.splits for s in sp.scenes for c in sp.scene_cams(s))
    for cam_file in spec.camera_files:
        w, h = first.size
        K = np.array([[float(w), 0.0, w / 2 - 0.5], [0.0, float(w), h / 2 - 0.5], [0.0, 0.0, 1.0]])
        save_camera_json(root / cam_file, CameraInfo(K=K, depth_scale=spec.splits[0].depth_scale, width=w, height=h))
    targets19: list[TestTarget] = []
    targets24: list[ImageTarget] = []
    for split in spec.splits:
        for scene in split.scenes:
            name_ = f"{scene:06d}" if isinstance(scene, int) else scene
            found = _write_scene(spec, split, scene, root / split.name / name_)
            if not split.name.startswith("test"):
                continue
            for im_id, insts in found.items():
                targets24.append(ImageTarget(int(scene), im_id))
                counts: dict[int, int] = {}
                for oid, vf in insts:
                    if vf >= 0.1:  # BOP19 targets: instances at least 10 % visible
                        counts[oid] = counts.get(oid, 0) + 1
                targets19 += [TestTarget(int(scene), im_id, oid, n) for oid, n in sorted(counts.items())]
    if spec.targets_bop19:
        save_test_targets(root / "test_targets_bop19.json", targets19)
    if spec.targets_bop24:
        save_image_targets(root / "test_targets_bop24.json", targets24)
    return root
