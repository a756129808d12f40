"""Write one split of a synthetic BOP dataset (what BlenderProc PBR data is to the paper).

Each scene is one random layout (targets, distractors, a textured ground plane) seen by
``images_per_scene`` random cameras, each with its own lights and background. A scene's random stream comes
from ``SeedSequence([seed, scene_id])``, so the files do not depend on the number of workers, and two runs
with one seed write identical bytes."""

from __future__ import annotations

import logging
import multiprocessing
import shutil
import time
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import MISSING, asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hccepose.bop import (
    CameraInfo,
    GTInfo,
    GTInstance,
    ModelInfo,
    TestTarget,
    image_filename,
    mask_filename,
    save_camera_json,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
    save_test_targets,
    write_depth,
    write_mask,
    write_rgb,
)
from hccepose.bop.images import DEPTH_MAX
from hccepose.bop.models_dir import load_models_dir, save_models_dir
from hccepose.bop.scene_files import load_camera_json
from hccepose.config import setting, validate
from hccepose.core.errors import ConfigError, MissingPathError, RunError
from hccepose.core.io import atomic_write_json, check_plain_name, is_owned, mark_owned, remove_owned
from hccepose.mesh import Mesh
from hccepose.render import render_rgb
from hccepose.synth.annotate import ImageAnnotation, annotate_image, projected_window
from hccepose.synth.cycles import CYCLES_DEVICES, CyclesSettings, require_bpy
from hccepose.synth.objects import BUILTIN_OBJECTS, builtin_object
from hccepose.synth.pbr_scene import PbrParams, pbr_view, render_pbr, sample_pbr_camera, sample_pbr_scene
from hccepose.synth.scene import (
    PLACEMENTS,
    CameraPose,
    LayoutParams,
    SceneLayout,
    camera_plane,
    sample_camera,
    sample_layout,
)
from hccepose.synth.sensor import DEPTH_SENSORS, apply_sensor
from hccepose.synth.shards import SHARD_RECORD, parse_shard, write_shard_record
from hccepose.synth.textures import TextureSource
from hccepose.synth.video import video_path

log = logging.getLogger(__name__)

#: BOP19 test targets are the objects with at least this visible fraction
TEST_TARGET_MIN_VISIB = 0.1


#: how synth renders the rgb images (``SynthConfig.renderer``): our rasteriser, or Cycles' path tracer (the extra
#: pbr) on scenes after BOP's PBR recipe (synth.pbr_scene)
RENDERERS = ("raster", "cycles")
#: the rgb file formats synth writes (``SynthConfig.rgb_format``)
RGB_FORMATS = ("jpg", "png")
#: the command name in the marker of the folders synth makes (core.io.OWNED_MARKER)
MADE_BY = "hccepose synth"
#: the completion record synth writes last in a split folder; a split whose marker names it and lacks it is
#: refused by the readers (core.io.check_split_complete)
SPLIT_COMPLETE_FILE = "synth.json"
#: the largest image side (8K): larger images would allocate gigabytes per render
MAX_IMAGE_SIDE = 8192


class SynthError(RunError):
    """The generator could not make a valid image (e.g. no camera sees a target after many tries)."""


class OutputExistsError(ConfigError, FileExistsError):
    """A file or folder synth would write exists and may not be replaced (``field``: the setting to change)."""


@dataclass(frozen=True)
class SynthConfig:
    """Everything that defines a synthetic split. Give ``models_dir`` (a BOP models/ folder) or ``objects``
    (built-in object names, ids 1, 2, ... in the order given). ``obj_ids`` restricts the targets (default:
    all models). Ranges are (low, high)."""

    out: str | Path = setting(help="dataset folder to write into")
    split: str = setting("train_pbr", help="split folder name (rgb as .jpg for *_pbr splits, else .png, unless "
                                           "rgb_format; test* splits also get test_targets_bop19.json)")
    scenes: int = setting(1, help="number of scenes (layouts)", min=1)
    images_per_scene: int = setting(10, help="cameras per scene", min=1)
    seed: int = setting(0, help="random seed; one seed gives identical files", min=0)
    models_dir: str | Path | None = setting(None, help="BOP models/ folder (obj_XXXXXX.ply [+ models_info.json])")
    objects: tuple[str, ...] = setting((), help="built-in objects (ids 1, 2, ... in this order)")
    obj_ids: tuple[int, ...] | None = setting(None, help="target objects (default: all)", min=1)
    width: int = setting(640, help="image width (pixels)", min=8, max=MAX_IMAGE_SIDE)
    height: int = setting(480, help="image height (pixels)", min=8, max=MAX_IMAGE_SIDE)
    K: tuple[float, float, float, float] | None = setting(None, help="fx, fy, cx, cy (default: BOP-like for the size)")
    targets_per_scene: tuple[int, int] = setting((2, 5), help="target instances per scene (low, high)", min=1)
    distractors: int = setting(3, help="procedural distractor objects per scene", min=0)
    placement: str = setting("mixed", help="mixed: random orientations on, above and off the plane; resting: every "
                                           "object in a stable resting pose on the plane, as physics would drop it",
                             choices=PLACEMENTS)
    textures_dir: str | Path | None = setting(None, help="images for backgrounds and textures (else procedural)")
    min_visib: float = setting(0.1, help="an image needs a target with at least this visible fraction; from it an "
                                         "instance counts as visible", min=0, max=1)
    visib_delta: float = setting(5.0, help="BOP's visibility tolerance (mm)", min=0)
    depth_scale: float = setting(0.1, help="depth PNG units in mm", above=0)
    depth_sensor: str = setting("perfect", help="depth images: perfect (the z-buffer) or realistic (noise growing "
                                "with distance, holes at edges and on dark or grazing surfaces: synth.sensor)",
                                choices=DEPTH_SENSORS)
    supersample: int = setting(2, help="RGB supersampling factor", min=1)
    jpg_quality: int = setting(95, help="JPEG quality", min=1, max=100)
    rgb_format: str | None = setting(None, help="rgb image files: jpg or png (default: jpg for *_pbr splits, as "
                                                "BlenderProc writes them, else png)", choices=RGB_FORMATS)
    first_scene_id: int = setting(0, help="id of the first scene", min=0)
    max_camera_tries: int = setting(50, help="cameras tried per image before giving up", min=1)
    max_layout_tries: int = setting(20, help="layouts tried per scene before giving up", min=1)
    workers: int = setting(1, help="synthesis processes (one scene each at a time)", min=1)
    overwrite: bool = setting(False, help="replace a split folder this program made")
    shard: str | None = setting(None, help="K/N: write only the K-th of N disjoint scene ranges, into the dataset "
                                           "folder OUT/shard-K-of-N (join the shards with synth-merge)")
    progress: bool = setting(True, help="a progress bar")
    renderer: str = setting("raster", help="raster: our exact rasteriser on random layouts; cycles: Blender's path "
                                           "tracer (the pbr extra: pip install -e \".[pbr]\") on objects dropped by "
                                           "physics into a box, as BOP's PBR images (masks and depth stay exact)",
                            choices=RENDERERS)
    device: str = setting("cpu", help="cycles: where it renders (cpu, cuda or optix)", choices=CYCLES_DEVICES)
    samples: int = setting(2, help="cycles: path-tracing samples per pixel (denoised by OpenImageDenoise)", min=1)
    video: bool = setting(False, help="each scene's images are the frames of a camera moving smoothly around it "
                                      "(synth.video; scene_gt for every frame)")
    video_speed: float = setting(2.0, help="video: the camera's turn about the scene (degrees per frame)")
    video_acceleration: float = setting(0.0, help="video: the change of that turn (degrees per frame per frame)")
    video_occlusions: int = setting(0, help="video: passes of an occluder that hides a whole target for a few "
                                            "frames", min=0)
    layout: LayoutParams = setting(default_factory=LayoutParams, flag=False,
                                   help="targets_per_scene/distractors/placement: above")

    def __post_init__(self) -> None:
        """The fields' own limits (:func:`validate`), then the rules its metadata cannot say (ConfigError naming
        the field)."""
        validate(self)
        if (self.models_dir is None) == (not self.objects):
            raise ConfigError("give exactly one of models_dir (a models/ folder) and objects (built-in names)",
                              field="models_dir")
        unknown = [name for name in self.objects if name not in BUILTIN_OBJECTS]
        if unknown:
            raise ConfigError(f"unknown built-in object(s) {unknown}; choose from {sorted(BUILTIN_OBJECTS)}",
                              field="objects")
        check_plain_name(self.split, "split")  # a folder name like train_pbr or test (ConfigError naming split)
        lo, hi = self.targets_per_scene
        if lo > hi:
            raise ConfigError(f"must be (low, high) with 1 <= low <= high, got {self.targets_per_scene!r}",
                              field="targets_per_scene")
        if self.K is not None and not (len(self.K) == 4 and self.K[0] > 0 and self.K[1] > 0):
            raise ConfigError(f"must be (fx, fy, cx, cy) with fx, fy > 0, got {self.K!r}", field="K")
        if self.obj_ids is not None and len(self.obj_ids) == 0:
            raise ConfigError("must list at least one id", field="obj_ids")
        parse_shard(self.shard, self.scenes)  # "K/N" with 1 <= K <= N <= scenes (ConfigError naming shard)
        if self.renderer == "cycles" and self.video:
            raise ConfigError("the cycles renderer writes still scenes: drop video or use the raster renderer",
                              field="renderer")

    @property
    def rgb_ext(self) -> str:
        """``rgb_format`` when given; else as BOP stores them: PBR renders as .jpg, everything else as .png."""
        if self.rgb_format is not None:
            return "." + self.rgb_format
        return ".jpg" if self.split.endswith("_pbr") else ".png"

    @property
    def is_test(self) -> bool:
        return self.split.startswith("test")


@dataclass
class SynthSummary:
    """What ``generate_split`` wrote."""

    out: str
    split: str
    scenes: int
    images: int
    instances: int
    visible_instances: int  # instances with visib_fract >= min_visib
    obj_ids: list[int]
    seconds: float
    images_per_second: float
    workers: int
    camera_tries: int  # cameras drawn in all (accepted + rejected)
    layout_tries: int

    def as_dict(self) -> dict:
        return asdict(self)


def default_camera(width: int, height: int) -> np.ndarray:
    """BOP-like intrinsics for an image size: fx ~ 586, fy ~ 587 and the principal point near the centre
    for 640x480, scaled with the width."""
    s = width / 640.0
    return np.array([[586.0 * s, 0.0, width / 2.0 + 3.5 * s], [0.0, 587.0 * s, height / 2.0 - 2.0 * s],
                     [0.0, 0.0, 1.0]])


def camera_matrix(cfg: SynthConfig) -> np.ndarray:
    if cfg.K is None:
        return default_camera(cfg.width, cfg.height)
    fx, fy, cx, cy = (float(v) for v in cfg.K)
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def load_objects(cfg: SynthConfig) -> tuple[dict[int, Mesh], dict[int, ModelInfo], list[int]]:
    """Meshes and models_info of all models, and the target ids (checked against the models)."""
    if cfg.models_dir is not None:
        models_dir = Path(cfg.models_dir)
        if not models_dir.is_dir():
            raise MissingPathError(f"not a folder: {models_dir}", field="models_dir")
        if not (models_dir / "models_info.json").is_file():
            log.warning("models folder %s has no models_info.json: computing diameters and boxes from the meshes "
                        "(no symmetries)", models_dir)
        meshes, infos = load_models_dir(models_dir)
        where, field = f"the models folder {models_dir}", "models_dir"
    else:
        meshes, infos = {}, {}
        for k, name in enumerate(cfg.objects, start=1):
            meshes[k], infos[k] = builtin_object(name)
        where, field = f"the built-in objects {' '.join(cfg.objects)} (ids 1..{len(cfg.objects)})", "objects"
    if not meshes:
        raise ConfigError(f"{where}: no models", field=field)
    ids = sorted(meshes) if cfg.obj_ids is None else [int(i) for i in cfg.obj_ids]
    missing = [i for i in ids if i not in meshes]
    if missing:
        raise ConfigError(f"object id(s) {missing} not in {where} (it has {sorted(meshes)})", field="obj_ids")
    return meshes, infos, ids


@dataclass
class _Context:
    """What a worker needs (sent once per worker process)."""

    cfg: SynthConfig
    meshes: dict[int, Mesh]
    infos: dict[int, ModelInfo]
    obj_ids: list[int]
    K: np.ndarray
    textures: TextureSource
    split_dir: Path
    layout: LayoutParams


@dataclass
class _SceneResult:
    scene_id: int
    images: int
    instances: int
    visible: int
    targets: list[TestTarget]
    camera_tries: int
    layout_tries: int


def _to_camera(cam: CameraPose, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return cam.R_w2c @ R, cam.R_w2c @ t + cam.t_w2c


def _try_camera(ctx: _Context, rng: np.random.Generator, layout: SceneLayout, frame=None):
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


def _write_image(ctx: _Context, scene_dir: Path, im_id: int, rgb: np.ndarray, ann: ImageAnnotation,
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


def _generate_scene(ctx: _Context, scene_id: int, on_image=None) -> _SceneResult:
    """Write the folder of one scene (re-drawing the layout when its cameras keep seeing nothing);
    ``on_image()`` is called after each image written (progress)."""
    cfg = ctx.cfg
    if cfg.renderer == "cycles":
        return _generate_pbr_scene(ctx, scene_id, on_image)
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
        files = _SceneFiles(ctx, scene_dir, scene_id)
        path = video_path(ctx, rng, layout) if cfg.video else None
        for im_id in range(cfg.images_per_scene):
            for _ in range(cfg.max_camera_tries if path is None else 1):
                camera_tries += 1
                found = _try_camera(ctx, rng, layout, None if path is None else path.frame(im_id))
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


class _SceneFiles:
    """What one scene writes beside its images: per image (:meth:`add`) the image files, its camera, GT poses,
    GT info and BOP test targets (instances with visib_fract >= TEST_TARGET_MIN_VISIB); at the end
    (:meth:`finish`) scene_camera / scene_gt / scene_gt_info."""

    def __init__(self, ctx: _Context, scene_dir: Path, scene_id: int) -> None:
        self.ctx, self.scene_dir, self.scene_id = ctx, scene_dir, scene_id
        self.cameras: dict = {}
        self.gts: dict = {}
        self.gt_infos: dict = {}
        self.targets: list[TestTarget] = []

    def add(self, im_id: int, rgb: np.ndarray, ann, cam: CameraPose, poses: list) -> None:  # noqa: ANN001
        """Image ``im_id``: its rgb and annotation files, and its targets' poses ``(obj_id, R, t)`` (camera)."""
        infos = _write_image(self.ctx, self.scene_dir, im_id, rgb, ann, self.scene_id)
        self.gt_infos[im_id] = infos
        self.cameras[im_id] = CameraInfo(self.ctx.K, self.ctx.cfg.depth_scale, cam.R_w2c, cam.t_w2c)
        self.gts[im_id] = [GTInstance(o, R, t) for o, R, t in poses]
        counts = Counter(o for (o, _, _), info in zip(poses, infos) if info.visib_fract >= TEST_TARGET_MIN_VISIB)
        self.targets += [TestTarget(self.scene_id, im_id, o, n) for o, n in sorted(counts.items())]

    def finish(self, camera_tries: int, layout_try: int) -> _SceneResult:
        """Write the scene's three JSON files; what the scene holds."""
        save_scene_camera(self.scene_dir / "scene_camera.json", self.cameras)
        save_scene_gt(self.scene_dir / "scene_gt.json", self.gts)
        save_scene_gt_info(self.scene_dir / "scene_gt_info.json", self.gt_infos)
        infos = [g for v in self.gt_infos.values() for g in v]
        return _SceneResult(self.scene_id, len(self.cameras), len(infos),
                            sum(g.visib_fract >= self.ctx.cfg.min_visib for g in infos), self.targets, camera_tries,
                            layout_try)


def _generate_pbr_scene(ctx: _Context, scene_id: int, on_image=None) -> _SceneResult:
    """:func:`_generate_scene` with Cycles: objects dropped by physics into a box (synth.pbr_scene), the rgb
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
        files = _SceneFiles(ctx, scene_dir, scene_id)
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


_WORKER_CTX: _Context | None = None
_WORKER_QUEUE = None


def _init_worker(ctx: _Context, queue) -> None:
    global _WORKER_CTX, _WORKER_QUEUE
    _WORKER_CTX, _WORKER_QUEUE = ctx, queue


def _worker(scene_id: int) -> _SceneResult:
    assert _WORKER_CTX is not None and _WORKER_QUEUE is not None
    return _generate_scene(_WORKER_CTX, scene_id, on_image=lambda: _WORKER_QUEUE.put(1))


def _warm_up() -> None:
    """Load the compiled render kernels once in this process, so forked workers inherit them."""
    from hccepose.synth.shapes import box_mesh

    box = box_mesh((10.0, 10.0, 10.0), texture=np.zeros((2, 2, 3), np.uint8))
    K = np.array([[8.0, 0.0, 4.0], [0.0, 8.0, 4.0], [0.0, 0.0, 1.0]])
    pose = (np.eye(3), np.array([0.0, 0.0, 50.0]))
    render_rgb([box], [pose], K, 8, 8, supersample=2, rng=0)
    annotate_image([(box, *pose)], [], K, 8, 8)


def _run_pool(ctx: _Context, scene_ids: list[int], bar: tqdm) -> list[_SceneResult]:
    """Scenes in ``ctx.cfg.workers`` forked processes; the bar advances per image written. A worker's
    exception reaches the caller; a worker that dies (crash, out of memory) raises SynthError, not a hang."""
    _warm_up()
    mp = multiprocessing.get_context("fork")
    queue = mp.Queue()
    results = []
    with ProcessPoolExecutor(min(ctx.cfg.workers, len(scene_ids)), mp_context=mp, initializer=_init_worker,
                             initargs=(ctx, queue)) as pool:
        pending = {pool.submit(_worker, sid): sid for sid in scene_ids}
        try:
            while pending:
                done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                while not queue.empty():
                    queue.get()
                    bar.update(1)
                for fut in done:
                    sid = pending.pop(fut)
                    try:
                        results.append(fut.result())
                    except BrokenProcessPool as e:
                        raise SynthError(f"a worker process died while writing scene {sid} (crash or out of "
                                         f"memory); try one worker (workers=1) to see the error") from e
        finally:
            for fut in pending:
                fut.cancel()
    bar.update(bar.total - bar.n)
    return results


def _prepare_output(cfg: SynthConfig, meshes: dict[int, Mesh], infos: dict[int, ModelInfo], K: np.ndarray) -> Path:
    out = Path(cfg.out)
    split_dir = out / cfg.split
    if split_dir.exists() and (not split_dir.is_dir() or any(split_dir.iterdir())):
        if not cfg.overwrite:
            raise OutputExistsError(f"{split_dir} exists and is not empty; set overwrite to replace it",
                                    field="overwrite")
        remove_owned(split_dir, "overwrite", made_by=MADE_BY)  # only what synth wrote in that split folder
    targets = out / "test_targets_bop19.json"
    if cfg.is_test and targets.is_file() and not is_owned(out):
        raise OutputExistsError(f"{targets} exists and was not written by hccepose (the dataset root carries no "
                                f"marker); refusing to overwrite it: write the test split into another folder",
                                field="out")
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        mark_owned(out, MADE_BY, what="dataset")  # a dataset root synth creates is its own
    if cfg.is_test and targets.is_file():
        targets.unlink()  # the previous run's targets never stand beside a new split: written again at the end
    scenes = [f"{sid:06d}" for sid in range(cfg.first_scene_id, cfg.first_scene_id + cfg.scenes)]
    mark_owned(split_dir, MADE_BY, files=scenes, what="split", split=cfg.split, seed=cfg.seed,
               complete_file=SPLIT_COMPLETE_FILE, settings=completing_settings(cfg))
    for name in ("models", "models_eval"):  # the BOP toolkit evaluates with models_eval/
        folder = out / name
        if cfg.models_dir is None or Path(cfg.models_dir).resolve() != folder.resolve():
            save_models_dir(folder, meshes, infos)
    camera = CameraInfo(K, cfg.depth_scale, width=cfg.width, height=cfg.height)
    if (out / "camera.json").is_file() and not is_owned(out):
        old = load_camera_json(out / "camera.json")
        if (old.width, old.height) != (cfg.width, cfg.height) or not np.allclose(old.K, K):
            raise OutputExistsError(f"{out / 'camera.json'} (not written by hccepose) has another camera "
                                    f"({old.width}x{old.height}); refusing to overwrite it: write into another "
                                    f"folder", field="out")
    save_camera_json(out / "camera.json", camera)
    return split_dir


def completing_settings(cfg: SynthConfig) -> dict:
    """The settings of ``cfg`` that define the split's content and differ from the defaults (paths as text), with
    ``overwrite`` set: what a rerun that completes an interrupted split is given (its ``out``: the dataset
    folder the split lies in)."""
    out = {}
    for f in fields(cfg):
        if f.name in ("out", "workers", "progress") or not f.metadata.get("flag", True):
            continue
        value = getattr(cfg, f.name)
        default = f.default_factory() if f.default_factory is not MISSING else f.default
        if default is not MISSING and value == default:
            continue
        value = str(value) if isinstance(value, Path) else list(value) if isinstance(value, tuple) else value
        if isinstance(value, (str, int, float, bool, list)):
            out[f.name] = value
    return {**out, "overwrite": True}


def generate_split(cfg: SynthConfig) -> SynthSummary:
    """Write ``cfg.out/cfg.split`` (scenes ``first_scene_id ..``), ``models/`` and ``models_eval/`` (the same
    meshes), ``camera.json`` and, for test splits, ``test_targets_bop19.json``. Returns what was written.
    With ``shard`` K/N: only the K-th scene range, into ``out/shard-K-of-N`` (:mod:`hccepose.synth.shards`)."""
    spec = parse_shard(cfg.shard, cfg.scenes)
    if spec is not None:
        lo, hi = spec.scene_range(cfg.first_scene_id, cfg.scenes)
        shard_cfg = replace(cfg, out=Path(cfg.out) / spec.folder_name, first_scene_id=lo, scenes=hi - lo, shard=None)
        if cfg.overwrite:  # a shard being rewritten is not finished until its record is written again
            (Path(shard_cfg.out) / SHARD_RECORD).unlink(missing_ok=True)
        summary = generate_split(shard_cfg)
        write_shard_record(Path(shard_cfg.out), cfg, spec, (lo, hi))
        return summary
    if cfg.renderer == "cycles":
        try:
            require_bpy()  # before anything is written
        except RunError as e:
            raise ConfigError(str(e), field="renderer") from e
    meshes, infos, obj_ids = load_objects(cfg)
    textures = TextureSource(cfg.textures_dir)
    K = camera_matrix(cfg)
    split_dir = _prepare_output(cfg, meshes, infos, K)
    layout = replace(cfg.layout, targets_per_scene=tuple(cfg.targets_per_scene), distractors=cfg.distractors,
                     placement=cfg.placement)
    ctx = _Context(cfg, meshes, infos, obj_ids, K, textures, split_dir, layout)
    scene_ids = list(range(cfg.first_scene_id, cfg.first_scene_id + cfg.scenes))
    start = time.perf_counter()
    bar = tqdm(total=cfg.scenes * cfg.images_per_scene, unit="img", desc=f"synth {cfg.split}",
               disable=not cfg.progress)
    try:
        if cfg.workers == 1 or cfg.scenes == 1:
            results = [_generate_scene(ctx, sid, on_image=lambda: bar.update(1)) for sid in scene_ids]
        else:
            results = _run_pool(ctx, scene_ids, bar)
    finally:
        bar.close()
    seconds = time.perf_counter() - start
    results.sort(key=lambda r: r.scene_id)
    if cfg.is_test:
        save_test_targets(Path(cfg.out) / "test_targets_bop19.json", [t for r in results for t in r.targets])
    images = sum(r.images for r in results)
    atomic_write_json(split_dir / SPLIT_COMPLETE_FILE, {"complete": True, "made_by": MADE_BY, "split": cfg.split,
                                                       "scenes": len(results), "images": images})
    return SynthSummary(
        out=str(cfg.out), split=cfg.split, scenes=len(results), images=images,
        instances=sum(r.instances for r in results), visible_instances=sum(r.visible for r in results),
        obj_ids=obj_ids, seconds=round(seconds, 3), images_per_second=round(images / max(seconds, 1e-9), 3),
        workers=cfg.workers, camera_tries=sum(r.camera_tries for r in results),
        layout_tries=sum(r.layout_tries for r in results))
