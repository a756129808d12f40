"""Writing one scene of a synthetic split: its layout (raster: a random layout on a textured plane; Cycles: a
rigid-body drop into a walled box), its cameras, and per image the rgb, depth and masks with scene_camera /
scene_gt / scene_gt_info (:func:`write_scene`). The split around it (settings, worker pool, targets, completion
record) is :mod:`hccepose.synth.generate`'s."""

from __future__ import annotations

import logging
import shutil
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hccepose.bop import (
    CameraInfo,
    GTInfo,
    GTInstance,
    ModelInfo,
    TestTarget,
    image_filename,
    mask_filename,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
    write_depth,
    write_mask,
    write_rgb,
)
from hccepose.bop.images import DEPTH_MAX
from hccepose.core.errors import RunError
from hccepose.mesh import Mesh
from hccepose.render import render_rgb
from hccepose.synth.annotate import ImageAnnotation, annotate_image, projected_window
from hccepose.synth.cycles import CyclesSettings
from hccepose.synth.pbr_scene import PbrParams, pbr_view, render_pbr, sample_pbr_camera, sample_pbr_scene
from hccepose.synth.scene import CameraPose, LayoutParams, SceneLayout, camera_plane, sample_camera, sample_layout
from hccepose.synth.sensor import apply_sensor
from hccepose.synth.textures import TextureSource
from hccepose.synth.video import video_path

log = logging.getLogger(__name__)

#: BOP19 test targets are the objects with at least this visible fraction
TEST_TARGET_MIN_VISIB = 0.1


class SynthError(RunError):
    """The generator could not make a valid image (e.g. no camera sees a target after many tries)."""


@dataclass
class SceneContext:
    """What a worker needs (sent once per worker process). ``cfg`` is the split's ``synth.generate.SynthConfig``
    (typed loosely: that module imports this one)."""

    cfg: Any
    meshes: dict[int, Mesh]
    infos: dict[int, ModelInfo]
    obj_ids: list[int]
    K: np.ndarray
    textures: TextureSource
    split_dir: Path
    layout: LayoutParams


@dataclass
class SceneResult:
    scene_id: int
    images: int
    instances: int
    visible: int
    targets: list[TestTarget]
    camera_tries: int
    layout_tries: int


def _to_camera(cam: CameraPose, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return cam.R_w2c @ R, cam.R_w2c @ t + cam.t_w2c


def try_camera(ctx: SceneContext, rng: np.random.Generator, layout: SceneLayout, frame=None):
    """One random camera; returns (camera, posed targets, posed occluders incl. the plane, annotation), or
    None when the camera is invalid (something behind it or too close) or sees no target well enough.
    ``frame``: (camera, extra occluders) of a video frame (synth.video), taken as it is (no visibility test)."""
    cfg, K = ctx.cfg, ctx.K
    cam = sample_camera(rng, layout, K[1, 1], cfg.height, ctx.layout) if frame is None else frame[0]
    near = max(10.0, 0.05 * cam.distance)
    plane = camera_plane(layout, cam, near)
    if plane is None:
        return None
    targets = [(p.mesh, *_to_camera(cam, p.R, p.t)) for p in layout.targets]
    occluders = [(p.mesh, *_to_camera(cam, p.R, p.t)) for p in layout.distractors + (frame or (0, []))[1]]
    for mesh, R, t in targets + occluders:
        if (mesh.vertices @ R[2] + t[2]).min() < near:
            return None
    max_window = 4 * cfg.width * cfg.height
    for mesh, R, t in targets:
        w = projected_window(mesh, K, R, t)
        if w.width * w.height > max_window:
            return None
    occluders.append((plane, cam.R_w2c, cam.t_w2c))
    ann = annotate_image(targets, occluders, K, cfg.width, cfg.height, cfg.visib_delta, max_window)
    if frame is None and not any(g.px_count_visib > 0 and g.visib_fract >= cfg.min_visib for g in ann.infos):
        return None
    return cam, targets, occluders, ann


#: the sensor model's random stream is SeedSequence([seed, scene_id, im_id, SENSOR_STREAM]), apart from the
#: scene's, so that the rgb, masks and poses do not depend on the depth sensor chosen
SENSOR_STREAM = 7


def write_image(ctx: SceneContext, scene_dir: Path, im_id: int, rgb: np.ndarray, ann: ImageAnnotation,
                 scene_id: int = 0) -> list[GTInfo]:
    """Write rgb, depth (through the sensor model with ``depth_sensor="realistic"``) and masks of one image;
    returns the gt_info with px_count_valid counted on the written (quantised) depth."""
    cfg = ctx.cfg
    write_rgb(scene_dir / "rgb" / image_filename(im_id, cfg.rgb_ext), rgb, jpg_quality=cfg.jpg_quality)
    depth = ann.depth
    if cfg.depth_sensor == "realistic":
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, scene_id, im_id, SENSOR_STREAM]))
        depth = apply_sensor(depth, rgb, ctx.K, rng, depth_scale=cfg.depth_scale)
    depth = np.where(np.rint(depth / cfg.depth_scale) <= DEPTH_MAX, depth, 0.0)  # too far: no depth, as a sensor
    write_depth(scene_dir / "depth" / image_filename(im_id, ".png"), depth, cfg.depth_scale)
    valid = np.rint(depth / cfg.depth_scale) > 0
    infos = []
    for gt_id, (mask, visib, info) in enumerate(zip(ann.masks, ann.masks_visib, ann.infos)):
        write_mask(scene_dir / "mask" / mask_filename(im_id, gt_id), mask)
        write_mask(scene_dir / "mask_visib" / mask_filename(im_id, gt_id), visib)
        info.px_count_valid = int((mask & valid).sum())
        infos.append(info)
    return infos


def write_scene(ctx: SceneContext, scene_id: int, on_image=None) -> SceneResult:
    """Write the folder of one scene (re-drawing the layout when its cameras keep seeing nothing);
    ``on_image()`` is called after each image written (progress)."""
    cfg = ctx.cfg
    if cfg.renderer == "cycles":
        return _write_pbr_scene(ctx, scene_id, on_image)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, scene_id]))
    scene_dir = ctx.split_dir / f"{scene_id:06d}"
    diameters = {i: ctx.infos[i].diameter for i in ctx.obj_ids}
    camera_tries = 0
    for layout_try in range(1, cfg.max_layout_tries + 1):
        if scene_dir.exists():
            shutil.rmtree(scene_dir)
        layout = sample_layout(rng, ctx.meshes, diameters, ctx.obj_ids, ctx.layout, ctx.textures)
        if not layout.targets:
            continue
        files = SceneFiles(ctx, scene_dir, scene_id)
        path = video_path(ctx, rng, layout) if cfg.video else None
        for im_id in range(cfg.images_per_scene):
            for _ in range(cfg.max_camera_tries if path is None else 1):
                camera_tries += 1
                found = try_camera(ctx, rng, layout, None if path is None else path.frame(im_id))
                if found is not None:
                    break
            else:
                break  # this layout is hopeless: draw another
            cam, targets, occluders, ann = found
            look = {"lights": None, "background": ctx.textures.sample(rng, cfg.height, cfg.width)} if path is None \
                else path.look
            posed = targets + occluders
            rgb = render_rgb([m for m, _, _ in posed], [(R, t) for _, R, t in posed], ctx.K, cfg.width,
                             cfg.height, supersample=cfg.supersample, rng=rng, **look)
            files.add(im_id, rgb, ann, cam, [(p.obj_id, R, t) for p, (_, R, t) in zip(layout.targets, targets)])
            if on_image is not None:
                on_image()
        else:
            return files.finish(camera_tries, layout_try)
        log.info("scene %d: layout %d gave no valid camera in %d tries; drawing a new layout",
                 scene_id, layout_try, cfg.max_camera_tries)
    if scene_dir.exists():
        shutil.rmtree(scene_dir)
    raise SynthError(
        f"scene {scene_id}: no camera saw a target object with visib_fract >= {cfg.min_visib} "
        f"({cfg.max_camera_tries} cameras for each of {cfg.max_layout_tries} layouts); lower min_visib, "
        f"use fewer distractors, or check the models' size (mm)")


class SceneFiles:
    """What one scene writes beside its images: per image (:meth:`add`) the image files, its camera, GT poses,
    GT info and BOP test targets (instances with visib_fract >= TEST_TARGET_MIN_VISIB); at the end
    (:meth:`finish`) scene_camera / scene_gt / scene_gt_info."""

    def __init__(self, ctx: SceneContext, scene_dir: Path, scene_id: int) -> None:
        self.ctx, self.scene_dir, self.scene_id = ctx, scene_dir, scene_id
        self.cameras: dict = {}
        self.gts: dict = {}
        self.gt_infos: dict = {}
        self.targets: list[TestTarget] = []

    def add(self, im_id: int, rgb: np.ndarray, ann, cam: CameraPose, poses: list) -> None:  # noqa: ANN001
        """Image ``im_id``: its rgb and annotation files, and its targets' poses ``(obj_id, R, t)`` (camera)."""
        infos = write_image(self.ctx, self.scene_dir, im_id, rgb, ann, self.scene_id)
        self.gt_infos[im_id] = infos
        self.cameras[im_id] = CameraInfo(self.ctx.K, self.ctx.cfg.depth_scale, cam.R_w2c, cam.t_w2c)
        self.gts[im_id] = [GTInstance(o, R, t) for o, R, t in poses]
        counts = Counter(o for (o, _, _), info in zip(poses, infos) if info.visib_fract >= TEST_TARGET_MIN_VISIB)
        self.targets += [TestTarget(self.scene_id, im_id, o, n) for o, n in sorted(counts.items())]

    def finish(self, camera_tries: int, layout_try: int) -> SceneResult:
        """Write the scene's three JSON files; what the scene holds."""
        save_scene_camera(self.scene_dir / "scene_camera.json", self.cameras)
        save_scene_gt(self.scene_dir / "scene_gt.json", self.gts)
        save_scene_gt_info(self.scene_dir / "scene_gt_info.json", self.gt_infos)
        infos = [g for v in self.gt_infos.values() for g in v]
        return SceneResult(self.scene_id, len(self.cameras), len(infos),
                            sum(g.visib_fract >= self.ctx.cfg.min_visib for g in infos), self.targets, camera_tries,
                            layout_try)


def _write_pbr_scene(ctx: SceneContext, scene_id: int, on_image=None) -> SceneResult:
    """:func:`write_scene` with Cycles: objects dropped by physics into a box (synth.pbr_scene), the rgb
    path traced, masks, visibility and depth from the exact rasteriser for the poses after physics."""
    cfg, K = ctx.cfg, ctx.K
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, scene_id]))
    scene_dir = ctx.split_dir / f"{scene_id:06d}"
    diameters = {i: ctx.infos[i].diameter for i in ctx.obj_ids}
    params, camera_tries = PbrParams(), 0
    for layout_try in range(1, cfg.max_layout_tries + 1):
        if scene_dir.exists():
            shutil.rmtree(scene_dir)
        scene = sample_pbr_scene(rng, ctx.meshes, diameters, ctx.obj_ids, ctx.layout, params, ctx.textures)
        if not scene.targets:
            continue
        files = SceneFiles(ctx, scene_dir, scene_id)
        for im_id in range(cfg.images_per_scene):
            for _ in range(cfg.max_camera_tries):
                camera_tries += 1
                cam = sample_pbr_camera(rng, scene, K[1, 1], cfg.height, ctx.layout, params)
                view = None if cam is None else pbr_view(scene, cam, K, cfg.width, cfg.height, cfg.visib_delta,
                                                         cfg.min_visib, 4 * cfg.width * cfg.height)
                if view is not None:
                    break
            else:
                break  # this scene is hopeless: drop another
            targets, _, ann = view
            settings = CyclesSettings(samples=cfg.samples, device=cfg.device, seed=int(rng.integers(2**31)))
            rgb = render_pbr(scene, cam, K, cfg.width, cfg.height, settings).rgb
            files.add(im_id, rgb, ann, cam, [(p.obj_id, R, t) for p, (_, R, t) in zip(scene.targets, targets)])
            if on_image is not None:
                on_image()
        else:
            return files.finish(camera_tries, layout_try)
        log.info("scene %d: drop %d gave no valid camera in %d tries; dropping again", scene_id, layout_try,
                 cfg.max_camera_tries)
    if scene_dir.exists():
        shutil.rmtree(scene_dir)
    raise SynthError(f"scene {scene_id}: no camera saw a target object with visib_fract >= {cfg.min_visib} "
                     f"({cfg.max_camera_tries} cameras for each of {cfg.max_layout_tries} drops); lower min_visib "
                     f"or use fewer distractors")
