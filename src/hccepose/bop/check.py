"""Validate a BOP dataset folder: every file the format defines, read and cross-checked, with a summary.

``check_dataset`` never stops at the first fault: each problem becomes one line naming the file and the field
(``PATH: image 3, instance 0: field 'visib_fract' ...``), and the summary counts scenes, images, objects,
instances and the visible-fraction histogram per split (and per camera type of a multi-sensor split). JSON files
are read in full; images, depth and masks are checked to exist for every image and decoded for the first
``decode`` images of each scene (0: all), where sizes, depth type and mask pixel counts / boxes are compared
with the annotations.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hccepose.bop import images
from hccepose.bop._util import read_json
from hccepose.bop.coco_gt import load_scene_gt_coco
from hccepose.bop.dataset import BopDataset, BopScene, BopSplit, mask_filename
from hccepose.bop.errors import BopFormatError
from hccepose.bop.models_dir import find_model_files
from hccepose.bop.scene_files import GTInfo, GTInstance, load_camera_json
from hccepose.bop.targets import load_image_targets, load_test_targets
from hccepose.core.errors import IncompleteSplitError
from hccepose.core.geometry import EMPTY_BOX, mask_box, rotation_problem
from hccepose.core.io import check_split_complete
from hccepose.core.model_info import ModelInfo

#: visible-fraction histogram: 10 bins [0, 0.1), ..., [0.9, 1.0] (1.0 in the last)
VISIB_BINS = 10
#: |visib_fract - px_count_visib / px_count_all| above this flags visib_fract
VISIB_FRACT_TOL = 1e-3


@dataclass
class SplitSummary:
    """What one split (one camera type of it) holds."""

    split: str
    cam: str | None
    scenes: int = 0
    images: int = 0
    instances: int = 0
    scenes_without_gt: int = 0  # no scene_gt file: private test GT (HB, ITODD, H3 test splits)
    obj_ids: list[int] = field(default_factory=list)
    visib_hist: list[int] = field(default_factory=lambda: [0] * VISIB_BINS)
    image_files: dict[str, int] = field(default_factory=dict)  # "rgb/.png" -> count
    image_sizes: list[tuple[int, int]] = field(default_factory=list)  # (width, height) seen
    depth_scales: list[float] = field(default_factory=list)
    decoded_images: int = 0
    coco_files: int = 0


@dataclass
class CheckReport:
    """The dataset's models and splits, and every problem found (empty when the folder is valid)."""

    root: str
    models: int = 0
    splits: list[SplitSummary] = field(default_factory=list)
    targets: dict[str, int] = field(default_factory=dict)  # file name -> entries
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict:
        return asdict(self) | {"ok": self.ok}


class _Collector:
    """Runs a check and turns a BopFormatError / ValueError / OSError into one problem line."""

    def __init__(self, problems: list[str]):
        self.problems = problems

    def add(self, text: str) -> None:
        self.problems.append(" ".join(text.split()))

    def run(self, fn: Callable[[], Any], default: Any = None) -> Any:
        try:
            return fn()
        except (BopFormatError, ValueError, OSError) as exc:
            self.add(str(exc))
            return default


def _split_complete(path: Path) -> None:
    """A problem (ValueError) when hccepose started writing the split and did not finish it."""
    try:
        check_split_complete(path)
    except IncompleteSplitError as exc:
        raise ValueError(str(exc)) from None


class _SceneChecker:
    """The checks of one scene folder read through one camera type."""

    def __init__(self, scene: BopScene, split: BopSplit, models: dict[int, ModelInfo] | None,
                 summary: SplitSummary, out: _Collector, decode: int):
        self.scene, self.split, self.models, self.summary, self.out = scene, split, models, summary, out
        self.decode = decode
        self.listing: dict[str, set[str]] = {}

    def files(self, folder: str) -> set[str] | None:
        """Names in a sub-folder of the scene (None when it does not exist), listed once."""
        if folder not in self.listing:
            path = self.scene.path / folder
            self.listing[folder] = set(os.listdir(path)) if path.is_dir() else None  # type: ignore[assignment]
        return self.listing[folder]

    def run(self) -> None:
        scene, out, s = self.scene, self.out, self.summary
        ids = out.run(lambda: scene.image_ids)
        if ids is None:
            return
        im_ids: list[int] = ids
        s.scenes += 1
        s.images += len(im_ids)
        cameras = {i: out.run(lambda i=i: scene.camera(i)) for i in im_ids} if scene.camera_path.is_file() else {}
        if not scene.camera_path.is_file():
            out.add(f"{scene.camera_path}: file not found (per-image cam_K and depth_scale)")
        for cam in cameras.values():
            if cam is not None and cam.depth_scale not in s.depth_scales:
                s.depth_scales.append(cam.depth_scale)
        gts = self.check_gt(im_ids)
        infos = self.check_gt_info(im_ids, gts)
        for k, im_id in enumerate(im_ids):
            self.check_image(im_id, cameras.get(im_id), gts.get(im_id), infos.get(im_id),
                             decode=self.decode == 0 or k < self.decode)
        if scene.gt_coco_path.is_file():
            s.coco_files += 1
            self.check_coco(im_ids, cameras, gts, im_ids if self.decode == 0 else im_ids[: self.decode])

    # ------------------------------------------------------------------ annotations

    def check_gt(self, im_ids: list[int]) -> dict[int, list[GTInstance]]:
        scene, out, s = self.scene, self.out, self.summary
        if not scene.gt_path.is_file():
            s.scenes_without_gt += 1
            return {}
        gt_ids = out.run(lambda: scene.gt_image_ids, [])
        if not gt_ids:
            return {}
        known = set(im_ids)
        extra = sorted(set(gt_ids) - known)
        if extra and scene.camera_path.is_file():
            out.add(f"{scene.gt_path}: images {extra[:5]} are not in {scene.camera_path.name}")
        missing = sorted(known - set(gt_ids))
        if missing and not self.split.name.startswith("onboarding_dynamic"):
            out.add(f"{scene.gt_path}: no entry for images {missing[:5]}" + (" ..." if len(missing) > 5 else ""))
        folder_obj = scene.scene_id if self.split.onboarding_names and not scene.name.isdigit() else None
        gts: dict[int, list[GTInstance]] = {}
        for im_id in gt_ids:
            insts = out.run(lambda im_id=im_id: scene.gt(im_id))
            if insts is None:
                continue
            gts[im_id] = insts
            for gt_id, g in enumerate(insts):
                where = f"{scene.gt_path}: image {im_id}, instance {gt_id}"
                bad = rotation_problem(g.R)
                if bad:
                    out.add(f"{where}: field 'cam_R_m2c' is {bad}")
                if not g.t[2] > 0:
                    out.add(f"{where}: field 'cam_t_m2c' has z = {g.t[2]:.4g} mm: the object is not in front of "
                            f"the camera")
                if self.models is not None and g.obj_id not in self.models:
                    out.add(f"{where}: field 'obj_id' {g.obj_id} is not in models_info.json")
                if folder_obj is not None and g.obj_id != folder_obj:
                    out.add(f"{where}: field 'obj_id' {g.obj_id} in the onboarding folder of object {folder_obj}")
                if g.obj_id not in s.obj_ids:
                    s.obj_ids.append(g.obj_id)
            s.instances += len(insts)
        return gts

    def check_gt_info(self, im_ids: list[int], gts: dict[int, list[GTInstance]]) -> dict[int, list[GTInfo]]:
        scene, out, s = self.scene, self.out, self.summary
        if not scene.has_gt_info:
            if gts:
                out.add(f"{scene.gt_info_path}: file not found ({scene.gt_path.name} has no visibility info)")
            return {}
        info_ids = out.run(lambda: scene.gt_info_image_ids, []) or []
        missing = sorted(set(gts) - set(info_ids))
        if info_ids and missing:
            out.add(f"{scene.gt_info_path}: no entry for images {missing[:5]}" + (" ..." if len(missing) > 5 else ""))
        infos: dict[int, list[GTInfo]] = {}
        for im_id in info_ids:
            if gts and im_id not in gts:
                out.add(f"{scene.gt_info_path}: image {im_id} is not in {scene.gt_path.name}")
                continue
            items = out.run(lambda im_id=im_id: scene.gt_info(im_id))
            if items is None:
                continue
            infos[im_id] = items
            for gt_id, g in enumerate(items):
                where = f"{scene.gt_info_path}: image {im_id}, instance {gt_id}"
                s.visib_hist[min(int(g.visib_fract * VISIB_BINS), VISIB_BINS - 1)] += 1
                if g.px_count_all > 0:
                    expect = g.px_count_visib / g.px_count_all
                    if abs(expect - g.visib_fract) > VISIB_FRACT_TOL:
                        out.add(f"{where}: field 'visib_fract' is {g.visib_fract:.4g} but px_count_visib / "
                                f"px_count_all = {expect:.4g}")
                for name in ("px_count_visib", "px_count_valid"):
                    v = getattr(g, name)
                    if not 0 <= v <= g.px_count_all:
                        out.add(f"{where}: field '{name}' is {v}, outside [0, px_count_all = {g.px_count_all}]")
                if g.bbox_visib != EMPTY_BOX and (g.bbox_visib[2] < 0 or g.bbox_visib[3] < 0):
                    out.add(f"{where}: field 'bbox_visib' has a negative size: {list(g.bbox_visib)}")
        return infos

    # ------------------------------------------------------------------ files

    def check_image(self, im_id: int, cam: Any, gt: list[GTInstance] | None, info: list[GTInfo] | None,
                    decode: bool) -> None:
        scene, out, s = self.scene, self.out, self.summary
        rgb_path = out.run(lambda: scene.rgb_path(im_id))
        size = scene.image_size(im_id) if cam is not None else None
        if rgb_path is not None:
            key = f"{rgb_path.parent.name}/{rgb_path.suffix.lower()}"
            s.image_files[key] = s.image_files.get(key, 0) + 1
        depth_dir = scene.dir_name("depth")
        has_depth = self.files(depth_dir) is not None
        depth_path = out.run(lambda: scene.depth_path(im_id)) if has_depth else None
        n = len(gt) if gt is not None else (len(info) if info is not None else 0)
        for kind in ("mask", "mask_visib"):
            names = self.files(scene.dir_name(kind))
            if names is None:
                continue
            lost = [k for k in range(n) if mask_filename(im_id, k) not in names]
            if lost:
                out.add(f"{scene.path / scene.dir_name(kind)}: image {im_id}: missing masks for gt_id(s) {lost[:5]}")
        if not decode:
            return
        s.decoded_images += 1
        shape = None
        if rgb_path is not None:
            img = out.run(lambda: images.read_rgb(rgb_path))
            if img is not None:
                shape = img.shape[:2]
                if size is not None and (img.shape[1], img.shape[0]) != size:
                    out.add(f"{rgb_path}: image is {img.shape[1]}x{img.shape[0]} but its camera says "
                            f"{size[0]}x{size[1]} (field 'width'/'height')")
        if shape is not None and (shape[1], shape[0]) not in s.image_sizes:
            s.image_sizes.append((shape[1], shape[0]))
        if depth_path is not None:
            raw = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
            if raw is None:
                out.add(f"{depth_path}: cannot decode image")
            elif raw.ndim != 2 or raw.dtype not in (np.uint16, np.float32):
                out.add(f"{depth_path}: depth must be one channel of 16-bit values, got {raw.dtype} shape {raw.shape}")
            elif shape is not None and raw.shape != shape:
                out.add(f"{depth_path}: depth is {raw.shape[1]}x{raw.shape[0]}, its image {shape[1]}x{shape[0]}")
        if info is None:
            return
        names = self.files(scene.dir_name("mask_visib"))
        for gt_id, g in enumerate(info):
            if names is None or mask_filename(im_id, gt_id) not in names:
                continue
            path = scene.mask_visib_path(im_id, gt_id)
            mask = out.run(lambda path=path: images.read_mask(path))
            if mask is None:
                continue
            where = f"{scene.gt_info_path}: image {im_id}, instance {gt_id}"
            if shape is not None and mask.shape != shape:
                out.add(f"{path}: mask is {mask.shape[1]}x{mask.shape[0]}, its image {shape[1]}x{shape[0]}")
                continue
            count = int(mask.sum())
            if count != g.px_count_visib:
                out.add(f"{where}: field 'px_count_visib' is {g.px_count_visib} but {path.name} has {count} pixels")
            box = mask_box(mask)
            if count and box != g.bbox_visib:
                out.add(f"{where}: field 'bbox_visib' is {list(g.bbox_visib)} but {path.name} spans {list(box)}")

    def check_coco(self, im_ids: list[int], cameras: dict, gts: dict[int, list[GTInstance]],
                   decoded: list[int]) -> None:
        """scene_gt_coco[_CAM].json against the scene: images, sizes, categories, boxes; the segmentations of
        the ``decoded`` images are decoded and their pixel counts compared with ``area``."""
        from hccepose.bop.detections import rle_to_mask

        scene, out = self.scene, self.out
        path = scene.gt_coco_path
        coco = out.run(lambda: load_scene_gt_coco(path))
        if coco is None:
            return
        known, decode_ids = set(im_ids), set(decoded)
        for im in coco.images.values():
            if im.id not in known:
                out.add(f"{path}: images: id {im.id} is not an image of the scene")
                continue
            size = scene.image_size(im.id) if cameras.get(im.id) is not None else None
            if size is not None and (im.width, im.height) != size:
                out.add(f"{path}: images: id {im.id}: field 'width'/'height' {im.width}x{im.height}, its camera "
                        f"says {size[0]}x{size[1]}")
        for im_id, anns in sorted(coco.annotations.items()):
            if im_id not in coco.images:
                out.add(f"{path}: annotations: field 'image_id' {im_id} is not in images")
                continue
            im = coco.images[im_id]
            per_obj = Counter(a.category_id for a in anns)
            have = Counter(g.obj_id for g in gts.get(im_id, []))
            for obj_id, k in sorted(per_obj.items()):
                if self.models is not None and obj_id not in self.models:
                    out.add(f"{path}: image {im_id}: field 'category_id' {obj_id} is not in models_info.json")
                elif gts and k > have[obj_id]:
                    out.add(f"{path}: image {im_id}: {k} annotations of object {obj_id} (field 'category_id') but "
                            f"{scene.gt_path.name} has {have[obj_id]} instances")
            for a in anns:
                x, y, w, h = a.bbox
                if w < 0 or h < 0 or x < 0 or y < 0 or x + w > im.width or y + h > im.height:
                    out.add(f"{path}: annotation {a.id}: field 'bbox' {list(a.bbox)} is not inside the "
                            f"{im.width}x{im.height} image")
                seg = a.segmentation
                if isinstance(seg, dict):
                    if list(seg.get("size", [])) != [im.height, im.width]:
                        out.add(f"{path}: annotation {a.id}: field 'segmentation' size {seg.get('size')} is not "
                                f"[{im.height}, {im.width}]")
                        continue
                    if im_id not in decode_ids:
                        continue
                    try:
                        mask = rle_to_mask(seg)
                    except (ValueError, TypeError) as exc:
                        out.add(f"{path}: annotation {a.id}: field 'segmentation' cannot be decoded ({exc})")
                        continue
                    if abs(int(mask.sum()) - a.area) > 0.5:
                        out.add(f"{path}: annotation {a.id}: field 'area' {a.area:g} but its segmentation has "
                                f"{int(mask.sum())} pixels")


def _check_models(ds: BopDataset, report: CheckReport, out: _Collector) -> dict[int, ModelInfo] | None:
    info_path = ds.models_dir / "models_info.json"
    if not ds.models_dir.is_dir():
        out.add(f"{ds.models_dir}: models folder not found (obj_XXXXXX.ply and models_info.json)")
        return None
    models = out.run(lambda: ds.models_info)
    if models is None:
        return None
    report.models = len(models)
    for folder in (ds.models_dir, ds.models_eval_dir):
        if not folder.is_dir():
            continue
        files = find_model_files(folder)
        lost = sorted(set(models) - set(files))
        if lost:
            out.add(f"{folder}: no model file for object id(s) {lost} of {info_path.name}")
    for obj_id, m in models.items():
        if not m.diameter > 0:
            out.add(f"{info_path}: object {obj_id}: field 'diameter' must be > 0, got {m.diameter}")
    return models


def _test_images(ds: BopDataset, splits: list[BopSplit], out: _Collector) -> dict[tuple[int, int], list | None]:
    """(scene_id, im_id) -> GT instances (None without GT) of every image of the test splits, all cameras."""
    images: dict[tuple[int, int], list | None] = {}
    for sp in splits:
        for cam in sp.cams or [None]:
            for scene in ds.split(sp.name, cam).scenes():
                if cam not in scene.cams:
                    continue
                gt_ids = set(out.run(lambda scene=scene: scene.gt_image_ids, []) or []) if scene.has_gt else set()
                for im_id in out.run(lambda scene=scene: scene.image_ids, []) or []:
                    key = (scene.scene_id, im_id)
                    if images.get(key) is None:
                        images[key] = out.run(lambda scene=scene, im_id=im_id: scene.gt(im_id)) if (
                            im_id in gt_ids) else None
    return images


def _check_targets(ds: BopDataset, splits: list[BopSplit], models: dict[int, ModelInfo] | None,
                   report: CheckReport, out: _Collector) -> None:
    """test_targets_bop19.json / test_targets_bop24.json against the test splits (when the folder has them)."""
    test_splits = [sp for sp in splits if sp.split == "test"]
    images = _test_images(ds, test_splits, out) if test_splits else {}
    where = ", ".join(sp.name for sp in test_splits)

    def known(item: str, key: tuple[int, int]) -> bool:
        if test_splits and key not in images:
            out.add(f"{item}: fields 'scene_id', 'im_id' ({key[0]}, {key[1]}) name no image of {where}")
            return False
        return True

    path = ds.root / "test_targets_bop19.json"
    if path.is_file():
        targets = out.run(lambda: load_test_targets(path), [])
        report.targets[path.name] = len(targets)
        for i, t in enumerate(targets):
            item = f"{path}: item {i}"
            if not known(item, (t.scene_id, t.im_id)):
                continue
            if models is not None and t.obj_id not in models:
                out.add(f"{item}: field 'obj_id' {t.obj_id} is not in models_info.json")
            if t.inst_count < 1:
                out.add(f"{item}: field 'inst_count' must be >= 1, got {t.inst_count}")
            gt = images.get((t.scene_id, t.im_id))
            if gt is not None and t.inst_count > (have := sum(g.obj_id == t.obj_id for g in gt)):
                out.add(f"{item}: field 'inst_count' is {t.inst_count} but the image has {have} instance(s) of "
                        f"object {t.obj_id}")
    path = ds.root / "test_targets_bop24.json"
    if path.is_file():
        raw = out.run(lambda: read_json(path), [])
        image_targets = out.run(lambda: load_image_targets(path), [])
        report.targets[path.name] = len(raw) if isinstance(raw, list) else 0
        if isinstance(raw, list) and len(raw) > len(image_targets) and image_targets:
            out.add(f"{path}: {len(raw) - len(image_targets)} entries repeat an image (fields 'scene_id', 'im_id')")
        for i, t in enumerate(image_targets):
            known(f"{path}: item {i}", (t.scene_id, t.im_id))


def check_dataset(root: str | Path, split: str | None = None, cam: str | None = None,
                  decode: int = 3) -> CheckReport:
    """Check a BOP dataset folder (all its splits, or ``split``; all camera types, or ``cam``). ``decode``:
    images per scene whose pixels are read (0: all). A missing folder or unknown split raises BopFormatError;
    everything else found wrong is a line of ``report.problems``."""
    if decode < 0:
        raise ValueError(f"decode must be >= 0, got {decode}")
    ds = BopDataset(root, require_complete=False)
    report = CheckReport(root=str(ds.root))
    out = _Collector(report.problems)
    models = _check_models(ds, report, out)
    for path in sorted(ds.root.glob("camera*.json")):
        out.run(lambda path=path: load_camera_json(path))
    names = ds.split_names
    if split is not None:
        if split not in names:
            raise BopFormatError(f"{ds.root}: no split folder {split!r} with scene folders (splits: "
                                 f"{', '.join(names) or 'none'})")
        names = [split]
    if not names:
        out.add(f"{ds.root}: no split folder with scene folders ({{scene_id:06d}} or obj_{{obj_id:06d}}[_side])")
    splits = []
    for name in names:
        base = ds.split(name)
        splits.append(base)
        out.run(lambda base=base: _split_complete(base.path))
        cams = base.cams if cam is None else [cam]
        if not cams:
            out.add(f"{base.path}: no scene folder has a scene_camera.json (or scene_camera_CAM.json)")
            cams = [None]
        for c in cams:
            sp = ds.split(name, c)
            summary = SplitSummary(split=name, cam=c)
            for scene in sp.scenes():
                if c not in scene.cams and (c is not None or scene.cams):
                    continue  # HOT3D: a Quest3 scene has no rgb files
                _SceneChecker(scene, sp, models, summary, out, decode).run()
            if summary.scenes == 0 and cam is not None:
                out.add(f"{sp.path}: no scene has the files of camera type {cam!r} (scene_camera_{cam}.json)")
            summary.obj_ids.sort()
            report.splits.append(summary)
    if split is None or split.startswith("test"):
        _check_targets(ds, splits, models, report, out)
    return report


def format_report(report: CheckReport) -> str:
    """The summary as text lines, then every problem, then a verdict line."""
    lines = [f"dataset {report.root}: {report.models} object models"]
    for s in report.splits:
        name = s.split + (f" (camera {s.cam})" if s.cam else "")
        inst = f"{s.instances} instances" + (
            "" if not s.scenes_without_gt else ", no GT" if s.scenes_without_gt == s.scenes
            else f", {s.scenes_without_gt} scenes without GT")
        files = ", ".join(f"{k} {v}" for k, v in sorted(s.image_files.items())) or "no images"
        sizes = ", ".join(f"{w}x{h}" for w, h in s.image_sizes) or "-"
        lines.append(f"  {name}: {s.scenes} scenes, {s.images} images, {len(s.obj_ids)} objects, {inst}; "
                     f"files {files}; sizes {sizes}; depth_scale {s.depth_scales or '-'}")
        if s.obj_ids:
            lines.append(f"    object ids {s.obj_ids}")
        if s.instances:
            edges = [f"{k / VISIB_BINS:.1f}" for k in range(VISIB_BINS)]
            lines.append("    visib_fract " + " ".join(f"{e}+:{n}" for e, n in zip(edges, s.visib_hist)))
    for name, n in report.targets.items():
        lines.append(f"  {name}: {n} entries")
    lines += [f"problem: {p}" for p in report.problems]
    lines.append("ok: no problems found" if report.ok else f"{len(report.problems)} problem(s) found")
    return "\n".join(lines)
