"""The Estimator: image + K + 2D detections -> 6D poses, one network per object (or one shared network for the
objects of a ``train --shared`` checkpoint).

Per object, all detections of one image go through its network as one batch (the objects of a shared network: all
their detections in one batch, one forward pass, each crop with its object's index):

    box --(1.5x square, core.geometry.square_crop)--> CropBox
        --core.crops.warp_image--> input crop (S x S) --network--> mask logit + front/back code logits at S/2
        --model.decode.decode_output (sigmoid, codec.decode, denormalise with the models_info box)-->
        mask probability and front/back xyz (mm) per crop pixel
        --pnp.solve_pose with geometry.crop_pixel_grid (image point of every output pixel)--> R, t

Score of a pose: the detection score times the PnP confidence (:func:`hccepose.pnp.confidence.pose_confidence`:
the share of the mask pixels whose front and back points the final pose reprojects within a fraction of the
object's apparent size, the front nearer than the back, lowered by the pose's spread and by how far a robust
refit moves it); below the setting ``min_confidence`` (default
``pnp.MIN_CONFIDENCE``) the pose is not a success but is kept with its (low) score (``has_pose``); no pose
found: score 0, NaN R and t. ``scoring`` picks the PnP's hypothesis ranking.
The predicted visible mask is also returned in image coordinates (the output crop warped back, nearest).

With a depth image (``estimate(image, K, boxes, depth=D)``, mm, 0 = none) each pose then goes through the RGB-D path
(:func:`hccepose.rgbd.solve_pose_rgbd`: 3D-3D RANSAC on the predicted front points against the measured ones,
fused with the RGB pose, ICP against the depth points when the estimator has the object's mesh); an instance whose
depth cannot be used keeps its RGB pose (``modality="rgb"``, ``depth_fallback`` says why, logged).

Without boxes, ``estimate(image, K)`` asks the estimator's detector (:class:`hccepose.detect.Detector`, or any
object with ``.obj_ids``, ``.name`` and ``.detect(image)``) and keeps the boxes of the objects that have a network.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import defaultdict
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from hccepose.config import ConfigError, InferenceSettings
from hccepose.core import codec
from hccepose.core.crops import crop_mask_to_image, warp_image
from hccepose.core.errors import RunError
from hccepose.core.geometry import CropBox, crop_pixel_grid, square_crop
from hccepose.core.model_info import ModelInfo
from hccepose.detect.boxes import BoxDetection
from hccepose.inference.runtime import RUNTIMES, OnnxPoseNetwork, check_runtime, default_threads
from hccepose.model.checkpoint_files import BEST_CHECKPOINT, LAST_CHECKPOINT, find_checkpoint
from hccepose.model.decode import DecodedOutput, decode_codes
from hccepose.pnp.solver import solve_pose
from hccepose.rgbd import ModelSurface, RGBDSettings, check_depth, solve_pose_rgbd

if TYPE_CHECKING:
    import torch

    from hccepose.mesh import Mesh
    from hccepose.model.checkpoint import SharedCheckpoint

# torch (and torchvision) are imported where a torch network is built or run: an Estimator of exported .onnx
# files runs without them (benchmarks/cold_start.py measures the import time this saves)

__all__ = ["RUNTIMES", "STAGES", "BoxDetector", "Estimator", "ObjectNetwork", "PoseEstimate", "crop_mask_to_image",
           "inference_settings", "resolve_checkpoint"]

log = logging.getLogger(__name__)

STAGES = ("crop", "network", "decode", "pnp", "depth")


class BoxDetector(Protocol):
    """What the Estimator needs of a 2D detector (:class:`hccepose.detect.Detector` is one)."""

    name: str

    @property
    def obj_ids(self) -> Sequence[int]: ...

    def detect(self, image: np.ndarray) -> list[BoxDetection]: ...


def inference_settings(settings: InferenceSettings | None = None, **overrides: Any) -> InferenceSettings:
    """``settings`` (default: the defaults) with ``overrides`` (InferenceSettings field names) applied and checked;
    an unknown name or a bad value raises ConfigError naming it."""
    base = settings if settings is not None else InferenceSettings()
    if not isinstance(base, InferenceSettings):
        raise ConfigError(f"settings must be an InferenceSettings, got {type(base).__name__}")
    names = {f.name for f in dataclasses.fields(InferenceSettings)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(f"unknown inference setting(s) {unknown}; known: {sorted(names)}")
    return dataclasses.replace(base, **overrides) if overrides else base  # replace() validates (__post_init__)


_SETTING_NAMES = frozenset(f.name for f in dataclasses.fields(InferenceSettings))


@dataclass
class ObjectNetwork:
    """A trained network for one object with what decoding its output needs. ``model``: a torch module (logits
    from normalised images) or an :class:`~hccepose.inference.runtime.OnnxPoseNetwork` (probabilities from uint8
    crops)."""

    obj_id: int
    model: torch.nn.Module | OnnxPoseNetwork
    info: ModelInfo
    scheme: str
    levels: int
    input_size: int
    output_size: int
    crop_scale: float = 1.5
    decode_levels: int | None = None  # decode from the first levels only (chosen at the end of training)
    head: int | None = None  # the object's index in a shared network (``model``: the one SharedCodeNetwork)

    @classmethod
    def from_onnx(cls, model: OnnxPoseNetwork) -> ObjectNetwork:
        """The network of an exported file, its settings read from the file's metadata."""
        m = model.metadata
        return cls(obj_id=int(m["obj_id"]), model=model, info=model.info, scheme=m["scheme"], levels=int(m["levels"]),
                   input_size=int(m["input_size"]), output_size=int(m["output_size"]),
                   crop_scale=float(m["crop_scale"]),
                   decode_levels=None if m["decode_levels"] is None else int(m["decode_levels"]))

    def to_onnx(self, threads: int | None = None, device: str = "cpu") -> ObjectNetwork:
        """This network (a torch module) exported in memory and run by onnxruntime."""
        from hccepose.model.export import pose_onnx_bytes, pose_record

        record = pose_record(self.obj_id, self.info, self.scheme, self.levels, self.decode_levels, self.crop_scale,
                             self.input_size, self.output_size, source=f"in-memory export of object {self.obj_id}")
        module = self.model
        if self.head is not None:  # one object of a shared network, exported on its own
            from hccepose.model.shared import ObjectView

            module = ObjectView(self.model, self.head)
        data = pose_onnx_bytes(module, self.input_size, codec.code_channels(self.scheme, self.levels), record)
        onnx_model = OnnxPoseNetwork(data, threads=threads, device=device, name=record["source"])
        return dataclasses.replace(self, model=onnx_model, head=None)


@dataclass(eq=False)
class PoseEstimate:
    """One detection's pose (R, t mm, model to camera) with the maps it came from (crop frame)."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    score: float
    success: bool
    reason: str
    inliers: int
    confidence: float
    detection: BoxDetection
    crop: CropBox
    crop_mask: np.ndarray
    front_xyz: np.ndarray
    back_xyz: np.ndarray
    codes: np.ndarray
    mask: np.ndarray | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    modality: str = "rgb"  # "rgbd" when a depth image set the pose
    depth_fallback: str = ""  # why a depth image given was not used for this pose

    @property
    def has_pose(self) -> bool:
        """True when R and t are a pose: a success, or a pose whose confidence is below ``min_confidence``
        (``success`` False, ``reason`` says so); False when no pose was found (NaN)."""
        return is_pose(self.R, self.t)


def is_pose(R: np.ndarray, t: np.ndarray) -> bool:
    """True when R and t are finite (PnP's "no pose" is NaN)."""
    return bool(np.all(np.isfinite(R)) and np.all(np.isfinite(t)))


class Estimator:
    """Pose estimation with one trained network per object id."""

    def __init__(self, networks: Sequence[ObjectNetwork], device: str = "cpu",
                 settings: InferenceSettings | None = None, detector: BoxDetector | None = None,
                 runtime: str = "torch", pnp_threads: int = 1, runtime_threads: int | None = None,
                 max_batch: int = 32, models: Mapping[int, Mesh] | None = None,
                 rgbd: RGBDSettings | None = None, **overrides: Any):
        """``settings``: how outputs become poses (:class:`hccepose.config.InferenceSettings`); ``overrides`` are
        its field names (``strategy="f"``, ``mask_threshold=0.7``, ...) applied over it. ``threshold_px``: the RANSAC
        inlier threshold in image pixels (the paper's 2 px), raised per crop to ``threshold_output_px`` network
        output pixels when those are larger (a coarse output, or a large object: a crop of side s at output size n
        makes each output pixel s / n image pixels wide). ``refine_error``: what the final PnP refinement minimises
        (``pnp.refine_pose``). ``mask_threshold``: the mask probability from which a pixel is the object's (its
        correspondences are used). ``detector``: where ``estimate`` takes boxes from when it is given none.

        ``runtime``: "torch", or "onnxruntime" (torch modules are exported in memory; networks of ONNX files need
        it). ``runtime_threads``: onnxruntime's intra-op threads (default: ``runtime.default_threads()``).
        ``pnp_threads``: PnP of that many instances at once (a thread pool over ``pnp.solve_pose``). ``max_batch``:
        crops per network call.

        ``models``: meshes by object id, for the RGB-D path's ICP (without an object's mesh its depth pose is the
        3D-3D RANSAC's); ``rgbd``: the RGB-D path's settings."""
        self.settings = inference_settings(settings, **overrides)
        self.models = dict(models or {})
        self.rgbd = rgbd or RGBDSettings()
        self._surfaces: dict[int, ModelSurface] = {}
        self.runtime = check_runtime(runtime)
        for name, value in (("pnp_threads", pnp_threads), ("max_batch", max_batch)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        self.pnp_threads, self.max_batch = pnp_threads, max_batch
        self._pool: ThreadPoolExecutor | None = None
        if len({n.obj_id for n in networks}) != len(networks):
            raise ValueError("two checkpoints are for the same object id")
        self.device = str(device)
        threads = runtime_threads if runtime_threads is not None else default_threads()
        self.networks: dict[int, ObjectNetwork] = {}
        for net in networks:
            if isinstance(net.model, OnnxPoseNetwork):
                if runtime != "onnxruntime":
                    raise ValueError(f"{net.model.name}: an ONNX network runs with runtime='onnxruntime' "
                                     f"(predict --runtime onnxruntime), not {runtime!r}")
            elif runtime == "onnxruntime":
                net = net.to_onnx(threads=threads, device=device)
            else:
                import torch

                net.model.to(torch.device(device), memory_format=torch.channels_last).eval()  # NHWC: faster
            self.networks[net.obj_id] = net
        self.detector: BoxDetector | None = None
        if detector is not None:
            self.set_detector(detector)

    def __getattr__(self, name: str) -> Any:
        """The settings read as attributes (``est.strategy``, ``est.seed``, ...: the Estimator's keyword arguments
        before InferenceSettings existed)."""
        if name in _SETTING_NAMES and "settings" in self.__dict__:
            return getattr(self.settings, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def set_detector(self, detector: BoxDetector) -> None:
        """Use ``detector`` for ``estimate`` without boxes. ValueError naming both id lists when it knows none of
        the networks' objects; its other objects are ignored, networks it cannot box are logged."""
        det_ids = sorted(int(i) for i in detector.obj_ids)
        common = set(det_ids) & set(self.networks)
        name = getattr(detector, "name", "detector")
        if self.networks and not common:
            raise ValueError(f"{name} detects objects {det_ids}, the pose checkpoints are for objects {self.obj_ids}: "
                             f"no object in common (a detector trained on another dataset?)")
        unboxed = sorted(set(self.networks) - common)
        if unboxed:
            log.warning("%s detects objects %s: the pose networks of objects %s get no boxes from it", name, det_ids,
                        unboxed)
        self.detector = detector

    def inlier_threshold(self, crop: CropBox, output_size: int) -> float:
        """The RANSAC threshold (image pixels) for one crop: see ``__init__``."""
        return max(self.threshold_px, self.threshold_output_px * crop.side / output_size)

    @classmethod
    def from_checkpoints(cls, paths: Sequence[str | Path], device: str = "cpu",
                         settings: InferenceSettings | None = None,
                         detector: str | Path | BoxDetector | None = None, runtime: str = "torch",
                         **kwargs: Any) -> Estimator:
        """Load checkpoints (files, run directories holding best.pt / last.pt, or with ``runtime="onnxruntime"``
        ``.onnx`` exports); ``detector``: a detector run folder (RUN/detector.pt), its file, or a detector object;
        ``kwargs``: the constructor's other keywords and setting overrides. The settings are checked, and the
        detector is loaded and matched with the checkpoints' objects, before any pose checkpoint is read."""
        if device.startswith("cuda"):
            import torch

            if not torch.cuda.is_available():
                raise RunError(f"device {device!r} requested but CUDA is not available")
        check_runtime(runtime)
        settings = inference_settings(settings, **{k: v for k, v in kwargs.items() if k in _SETTING_NAMES})
        options = {k: v for k, v in kwargs.items() if k not in _SETTING_NAMES}
        if isinstance(detector, (str, Path)):
            from hccepose.detect.export import load_detector

            detector = load_detector(detector, device=device)
        threads = options.get("runtime_threads") or default_threads()
        networks = []
        for path in paths:
            if Path(path).suffix == ".onnx":
                if runtime != "onnxruntime":
                    raise ValueError(f"{path}: an ONNX file runs with runtime='onnxruntime' (predict --runtime "
                                     f"onnxruntime), not {runtime!r}")
                networks.append(ObjectNetwork.from_onnx(OnnxPoseNetwork(path, threads=threads, device=device)))
                continue
            from hccepose.model.checkpoint import SharedCheckpoint, build_model, load_any_checkpoint

            ckpt = load_any_checkpoint(resolve_checkpoint(path))
            if isinstance(ckpt, SharedCheckpoint):
                networks.extend(shared_networks(ckpt))
                continue
            networks.append(ObjectNetwork(
                obj_id=ckpt.obj_id, model=build_model(ckpt, "cpu"), info=ckpt.info, scheme=ckpt.scheme,
                levels=ckpt.levels, input_size=ckpt.input_size, output_size=ckpt.output_size,
                crop_scale=ckpt.crop_scale, decode_levels=ckpt.decode_levels,
            ))
        return cls(networks, device=device, settings=settings, detector=detector, runtime=runtime, **options)

    @property
    def obj_ids(self) -> list[int]:
        return sorted(self.networks)

    def detect(self, image_rgb: np.ndarray) -> list[BoxDetection]:
        """The detector's boxes of the objects that have a network, best first (ValueError without a detector)."""
        if self.detector is None:
            raise ValueError("no detections given and the Estimator has no detector: pass detections=[...], or "
                             "build it with a detector (Estimator.from_checkpoints(paths, detector=RUN) or "
                             "Estimator(networks, detector=...))")
        return [d for d in self.detector.detect(_check_image(image_rgb)) if d.obj_id in self.networks]

    def estimate(self, image_rgb: np.ndarray, K: np.ndarray, detections: Sequence[BoxDetection] | None = None,
                 image_mask: bool = True, depth: np.ndarray | None = None) -> list[PoseEstimate]:
        """Poses for the detections whose object has a network (others are ignored), in detection order. With no
        ``detections``, the estimator's detector gives them (:meth:`detect`). ``depth``: the registered depth
        image (H, W) in mm (0 = no measurement) for the RGB-D path (ValueError when its size is not the
        image's)."""
        return self.estimate_batch([image_rgb], [K], None if detections is None else [detections], image_mask,
                                   None if depth is None else [depth])[0]

    def estimate_batch(self, images: Sequence[np.ndarray], Ks: Sequence[np.ndarray],
                       detections: Sequence[Sequence[BoxDetection] | None] | None = None,
                       image_mask: bool = True, depths: Sequence[np.ndarray | None] | None = None
                       ) -> list[list[PoseEstimate]]:
        """:meth:`estimate` of several images at once: per object, the crops of all images go through its network
        together (at most ``max_batch`` per call), then the PnP of every instance (``pnp_threads`` at a time, a
        call's instances starting while the next call runs).
        ``detections``: one list per image (None, or a None entry: the detector's); ``depths``: one depth image
        (or None) per image. Returns one list per image."""
        images = [_check_image(im) for im in images]
        Ks = [_check_K(K) for K in Ks]
        if len(Ks) != len(images):
            raise ValueError(f"estimate_batch: {len(images)} images but {len(Ks)} camera matrices")
        given = [None] * len(images) if detections is None else list(detections)
        if len(given) != len(images):
            raise ValueError(f"estimate_batch: {len(images)} images but {len(given)} detection lists")
        depth_list = [None] * len(images) if depths is None else list(depths)
        if len(depth_list) != len(images):
            raise ValueError(f"estimate_batch: {len(images)} images but {len(depth_list)} depth images")
        depth_list = [None if d is None else check_depth(d, im.shape[:2], f"depth of image {i}")
                      for i, (im, d) in enumerate(zip(images, depth_list))]
        dets = [self.detect(im) if d is None else list(d) for im, d in zip(images, given)]
        groups: dict[tuple[str, int], list[tuple[int, int]]] = defaultdict(list)  # per network module
        for i, image_dets in enumerate(dets):
            for j, det in enumerate(image_dets):
                if det.obj_id in self.networks:
                    net = self.networks[det.obj_id]
                    groups[("object", det.obj_id) if net.head is None else ("shared", id(net.model))].append((i, j))
        if any(d is not None for d in depth_list):
            for obj_id in {dets[i][j].obj_id for items in groups.values() for i, j in items}:
                self.surface(obj_id)  # built here, not by the PnP threads
        jobs: list[_PnPJob] = []
        pending: list[_PnPJob | Future[PoseEstimate]] = []
        for items in groups.values():
            for start in range(0, len(items), self.max_batch):
                chunk = items[start:start + self.max_batch]
                net = self.networks[dets[chunk[0][0]][chunk[0][1]].obj_id]
                ready = self._network_stage(net, images, Ks, dets, chunk, image_mask, depth_list)
                jobs.extend(ready)
                pending.extend(self._start_pnp(ready))  # with PnP threads: solved while the next network call runs
        out: list[dict[int, PoseEstimate]] = [{} for _ in images]
        for job, est in zip(jobs, (p.result() if isinstance(p, Future) else self._pnp_stage(p) for p in pending)):
            out[job.image][job.index] = est
        return [[o[j] for j in sorted(o)] for o in out]

    def _start_pnp(self, jobs: list[_PnPJob]) -> list[_PnPJob | Future[PoseEstimate]]:
        """With ``pnp_threads`` > 1, the jobs submitted to the PnP thread pool (their futures); else the jobs, solved
        one by one in this thread after the last network call."""
        if self.pnp_threads == 1:
            return list(jobs)
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.pnp_threads, thread_name_prefix="hccepose-pnp")
        return [self._pool.submit(self._pnp_stage, job) for job in jobs]

    def probabilities(self, net: ObjectNetwork, crops: np.ndarray, heads: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """uint8 crops [B, S, S, 3] -> (mask probability [B, h, w], code probabilities [B, 2, h, w, C]) with the
        estimator's runtime, float32 numpy. ``heads``: for a shared network, each crop's object index [B]
        (default: all ``net.head``)."""
        if isinstance(net.model, OnnxPoseNetwork):
            return net.model(crops)
        import torch

        from hccepose.core.images import normalise_images
        from hccepose.model.decode import output_probabilities

        with torch.inference_mode():
            x = normalise_images(torch.from_numpy(crops).to(self.device), channels_last=True)
            if net.head is None:
                out = net.model(x)
            else:
                index = np.full(len(crops), net.head) if heads is None else np.asarray(heads)
                out = net.model(x, torch.from_numpy(index.astype(np.int64)).to(self.device))
            return output_probabilities(out, codec.code_channels(net.scheme, net.levels))

    def _network_stage(self, net: ObjectNetwork, images: list[np.ndarray], Ks: list[np.ndarray],
                       dets: list[list[BoxDetection]], items: list[tuple[int, int]], image_mask: bool,
                       depths: list[np.ndarray | None] | None = None) -> list[_PnPJob]:
        """Crop, network and decode of ``items`` ((image, detection) index pairs of one object, or of the objects of
        one shared network: then one forward pass for all of them, each decoded with its own object's box)."""
        t0 = time.perf_counter()
        nets = [self.networks[dets[i][j].obj_id] for i, j in items]
        crops = [square_crop(dets[i][j].bbox, scale=n.crop_scale) for (i, j), n in zip(items, nets)]
        batch = np.stack([warp_image(images[i], c, n.input_size) for (i, _), c, n in zip(items, crops, nets)])
        t1 = time.perf_counter()
        heads = None if net.head is None else np.array([n.head for n in nets])
        mask_prob, codes = self.probabilities(net, batch, heads)
        t2 = time.perf_counter()
        obj_ids = np.array([n.obj_id for n in nets])
        decoded: dict[int, tuple[DecodedOutput, np.ndarray]] = {}
        for obj_id in dict.fromkeys(obj_ids.tolist()):  # each object's crops with its box and decode levels
            o = self.networks[obj_id]
            sel = np.flatnonzero(obj_ids == obj_id)
            m, c = (mask_prob, codes) if len(sel) == len(items) else (mask_prob[sel], codes[sel])
            xyz = decode_codes(c, o.scheme, o.levels, o.info, o.decode_levels, dtype=np.float32)
            position = np.empty(len(items), dtype=int)
            position[sel] = np.arange(len(sel))
            decoded[obj_id] = (DecodedOutput(mask_prob=m, mask=m >= self.mask_threshold, codes=c, front_xyz=xyz[:, 0],
                                             back_xyz=xyz[:, 1]), position)
        t3 = time.perf_counter()
        n = len(items)
        shared = {"crop": (t1 - t0) * 1e3 / n, "network": (t2 - t1) * 1e3 / n, "decode": (t3 - t2) * 1e3 / n}
        return [_PnPJob(i, j, o, dets[i][j], crop, Ks[i], images[i].shape[:2] if image_mask else None,
                        decoded[o.obj_id][0], int(decoded[o.obj_id][1][b]), shared,
                        None if depths is None else depths[i])
                for b, ((i, j), crop, o) in enumerate(zip(items, crops, nets))]

    def surface(self, obj_id: int) -> ModelSurface | None:
        """The surface samples ICP aligns for ``obj_id`` (from ``models``, built once), None without its mesh."""
        if obj_id not in self._surfaces and obj_id in self.models:
            self._surfaces[obj_id] = ModelSurface.from_mesh(self.models[obj_id])
        return self._surfaces.get(obj_id)

    def _depth_stage(self, job: _PnPJob, grid: np.ndarray, threshold_px: float, R: np.ndarray, t: np.ndarray,
                     success: bool, full_mask: np.ndarray | None):
        """The RGB-D path of one instance (:func:`hccepose.rgbd.solve_pose_rgbd`); a fallback is logged."""
        dec, b, det = job.decoded, job.batch_index, job.detection
        res = solve_pose_rgbd(dec.mask[b], dec.front_xyz[b], grid, job.K, job.depth, job.net.info.diameter, R, t,
                              success, threshold_px, surface=self.surface(det.obj_id), settings=self.rgbd,
                              rng=self.seed, image_mask=full_mask)
        if res.modality != "rgbd":
            log.warning("object %d, box %s: %s", det.obj_id, [round(v, 1) for v in det.bbox], res.fallback)
        return res

    def _pnp_stage(self, job: _PnPJob) -> PoseEstimate:
        net, dec, b, crop = job.net, job.decoded, job.batch_index, job.crop
        t4 = time.perf_counter()
        grid, threshold_px = crop_pixel_grid(crop, net.output_size), self.inlier_threshold(crop, net.output_size)
        pnp = solve_pose(dec.mask[b], dec.front_xyz[b], dec.back_xyz[b], grid, job.K, strategy=self.strategy,
                         iterations=self.iterations, threshold_px=threshold_px, rng=self.seed,
                         refine_error=self.refine_error, scoring=self.scoring, min_confidence=self.min_confidence)
        t5 = time.perf_counter()
        R, t, success, confidence, modality, fallback, depth_ms = pnp.R, pnp.t, pnp.success, pnp.confidence, \
            "rgb", "", {}
        shape = job.image_shape or (job.depth.shape if job.depth is not None else None)
        full_mask = crop_mask_to_image(dec.mask[b], crop, shape) if shape is not None else None
        if job.depth is not None:
            t6 = time.perf_counter()
            res = self._depth_stage(job, grid, threshold_px, R, t, success, full_mask)
            depth_ms = {"depth": (time.perf_counter() - t6) * 1e3}
            if res.modality == "rgbd":
                R, t, success, confidence, modality = res.R, res.t, res.success, res.confidence, "rgbd"
            fallback = res.fallback
        full_mask = full_mask if job.image_shape is not None else None
        det = job.detection
        return PoseEstimate(
            obj_id=det.obj_id, R=R, t=t, score=float(det.score * confidence) if is_pose(R, t) else 0.0,
            success=success, reason=pnp.reason if modality == "rgb" else ("" if success else
            f"depth confidence {confidence:.3f} below {self.rgbd.min_confidence:g}"), inliers=pnp.inliers,
            confidence=confidence,
            detection=det, crop=crop, crop_mask=dec.mask[b], front_xyz=dec.front_xyz[b],
            back_xyz=dec.back_xyz[b], codes=dec.channel_first_codes(b), mask=full_mask,
            timings_ms={**job.shared_ms, "pnp": (t5 - t4) * 1e3, **depth_ms}, modality=modality,
            depth_fallback=fallback,
        )


@dataclass(eq=False)
class _PnPJob:
    """One instance between the network stage and PnP: detection ``index`` of image ``image``, sample
    ``batch_index`` of ``decoded``; ``image_shape`` when the image-sized mask is wanted."""

    image: int
    index: int
    net: ObjectNetwork
    detection: BoxDetection
    crop: CropBox
    K: np.ndarray
    image_shape: tuple[int, int] | None
    decoded: DecodedOutput
    batch_index: int
    shared_ms: dict[str, float]
    depth: np.ndarray | None = None


def shared_networks(ckpt: SharedCheckpoint) -> list[ObjectNetwork]:
    """One ObjectNetwork per object of a shared checkpoint, all holding the same network module (built once)."""
    from hccepose.model.checkpoint import build_shared_model

    model = build_shared_model(ckpt, "cpu")
    return [ObjectNetwork(obj_id=obj_id, model=model, info=ckpt.infos[obj_id], scheme=ckpt.scheme, levels=ckpt.levels,
                          input_size=ckpt.input_size, output_size=ckpt.output_size, crop_scale=ckpt.crop_scale,
                          decode_levels=ckpt.decode_levels.get(obj_id), head=k)
            for k, obj_id in enumerate(ckpt.obj_ids)]


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or a run directory's best.pt (else last.pt)."""
    path = Path(path)
    if path.is_dir():
        found = find_checkpoint(path)
        if found is None:
            raise FileNotFoundError(f"{path}: run directory has no {BEST_CHECKPOINT} or {LAST_CHECKPOINT}")
        return found
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    return path


def _check_K(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"K must be a finite 3x3 matrix, got shape {K.shape}")
    return K


def _check_image(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be RGB uint8 of shape (H, W, 3), got {image.dtype} {image.shape}")
    return np.ascontiguousarray(image)
