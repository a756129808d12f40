"""Write one split of a synthetic BOP dataset (what BlenderProc PBR data is to the paper).

Each scene is one random layout (targets, distractors, a textured ground plane) seen by
``images_per_scene`` random cameras, each with its own lights and background. A scene's random stream comes
from ``SeedSequence([seed, scene_id])``, so the files do not depend on the number of workers, and two runs
with one seed write identical bytes. One scene is written by :mod:`hccepose.synth.scene_writer`; this module
holds the split's settings and everything around the scenes (outputs, worker pool, shards, targets, the
completion record)."""

from __future__ import annotations

import logging
import multiprocessing
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import MISSING, asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hccepose.bop import (
    CameraInfo,
    ModelInfo,
    save_camera_json,
    save_test_targets,
)
from hccepose.bop.models_dir import load_models_dir, save_models_dir
from hccepose.bop.scene_files import load_camera_json
from hccepose.config import setting, validate
from hccepose.core.errors import ConfigError, MissingPathError, RunError
from hccepose.core.io import atomic_write_json, check_plain_name, is_owned, mark_owned, remove_owned
from hccepose.mesh import Mesh
from hccepose.render import render_rgb
from hccepose.synth import scene_writer
from hccepose.synth.annotate import annotate_image
from hccepose.synth.cycles import CYCLES_DEVICES, require_bpy
from hccepose.synth.objects import BUILTIN_OBJECTS, builtin_object
from hccepose.synth.scene import (
    PLACEMENTS,
    LayoutParams,
)
from hccepose.synth.scene_writer import SceneContext, SceneResult, SynthError
from hccepose.synth.sensor import DEPTH_SENSORS
from hccepose.synth.shards import SHARD_RECORD, parse_shard, write_shard_record
from hccepose.synth.textures import TextureSource

log = logging.getLogger(__name__)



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


_WORKER_CTX: SceneContext | None = None
_WORKER_QUEUE = None


def _init_worker(ctx: SceneContext, queue) -> None:
    global _WORKER_CTX, _WORKER_QUEUE
    _WORKER_CTX, _WORKER_QUEUE = ctx, queue


def _worker(scene_id: int) -> SceneResult:
    assert _WORKER_CTX is not None and _WORKER_QUEUE is not None
    return scene_writer.write_scene(_WORKER_CTX, scene_id, on_image=lambda: _WORKER_QUEUE.put(1))


def _warm_up() -> None:
    """Load the compiled render kernels once in this process, so forked workers inherit them."""
    from hccepose.synth.shapes import box_mesh

    box = box_mesh((10.0, 10.0, 10.0), texture=np.zeros((2, 2, 3), np.uint8))
    K = np.array([[8.0, 0.0, 4.0], [0.0, 8.0, 4.0], [0.0, 0.0, 1.0]])
    pose = (np.eye(3), np.array([0.0, 0.0, 50.0]))
    render_rgb([box], [pose], K, 8, 8, supersample=2, rng=0)
    annotate_image([(box, *pose)], [], K, 8, 8)


def _run_pool(ctx: SceneContext, scene_ids: list[int], bar: tqdm) -> list[SceneResult]:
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
    ctx = SceneContext(cfg, meshes, infos, obj_ids, K, textures, split_dir, layout)
    scene_ids = list(range(cfg.first_scene_id, cfg.first_scene_id + cfg.scenes))
    start = time.perf_counter()
    bar = tqdm(total=cfg.scenes * cfg.images_per_scene, unit="img", desc=f"synth {cfg.split}",
               disable=not cfg.progress)
    try:
        if cfg.workers == 1 or cfg.scenes == 1:
            results = [scene_writer.write_scene(ctx, sid, on_image=lambda: bar.update(1)) for sid in scene_ids]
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
