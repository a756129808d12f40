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
refit moves it); below the setting ``pnp.min_confidence`` (default
``pnp.MIN_CONFIDENCE``) the pose is not a success but is kept with its (low) score (``has_pose``); no pose
found: score 0, NaN R and t. ``pnp.scoring`` picks the PnP's hypothesis ranking.
The predicted visible mask is also returned in image coordinates (the output crop warped back, nearest).

With a depth image (``estimate(image, K, boxes, depth=D)``, mm, 0 = none) each pose then goes through the RGB-D path
(:func:`hccepose.rgbd.solve_pose_rgbd`: 3D-3D RANSAC on the predicted front points against the measured ones,
fused with the RGB pose, ICP against the depth points when the estimator has the object's mesh); an instance whose
depth cannot be used keeps its RGB pose (``modality="rgb"``, ``depth_fallback`` says why, logged).

Without boxes, ``estimate(image, K)`` asks the estimator's detector (:class:`hccepose.detect.Detector`, or any
object with ``.obj_ids``, ``.name`` and ``.detect(image)``) and keeps the boxes of the objects that have a network.

With an ``output_cache`` (:class:`hccepose.inference.cache.OutputCache`) the network outputs of crops seen before
are reused (settings that act after the network, compared on the same images, run the network once).
"""

from __future__ import annotations

import logging
import time
from collections import defaultdict
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hccepose.config import ConfigError
from hccepose.core import codec
from hccepose.core.camera import check_intrinsics
from hccepose.core.crops import crop_mask_to_image, warp_image
from hccepose.core.errors import RunError
from hccepose.core.geometry import CropBox, crop_pixel_grid, square_crop
from hccepose.detect.boxes import BoxDetection
from hccepose.inference.cache import OutputCache
from hccepose.inference.networks import ObjectNetwork, load_networks, resolve_checkpoint, shared_networks
from hccepose.inference.poses import STAGES, BoxDetector, PnPJob, PoseEstimate, check_image, is_pose
from hccepose.inference.runtime import RUNTIMES, OnnxPoseNetwork, check_runtime, default_threads
from hccepose.inference.settings import InferenceSettings, inference_settings, is_setting
from hccepose.model.decode import DecodedOutput, decode_codes
from hccepose.pnp.solver import solve_pose
from hccepose.rgbd import ModelSurface, check_depth, solve_pose_rgbd

if TYPE_CHECKING:
    from hccepose.mesh import Mesh

# torch (and torchvision) are imported where a torch network is built or run: an Estimator of exported .onnx
# files runs without them (benchmarks/cold_start.py measures the import time this saves)

__all__ = ["RUNTIMES", "STAGES", "BoxDetector", "Estimator", "ObjectNetwork", "OutputCache", "PoseEstimate",
           "crop_mask_to_image", "inference_settings", "is_pose", "resolve_checkpoint", "shared_networks"]

log = logging.getLogger(__name__)


class Estimator:
    """Pose estimation with one trained network per object id."""

    def __init__(self, networks: Sequence[ObjectNetwork], device: str = "cpu",
                 settings: InferenceSettings | None = None, detector: BoxDetector | None = None,
                 runtime: str = "torch", pnp_threads: int = 1, runtime_threads: int | None = None,
                 max_batch: int = 32, models: Mapping[int, Mesh] | None = None,
                 output_cache: OutputCache | None = None, **overrides: Any):
        """``settings``: how outputs become poses (:class:`hccepose.inference.settings.InferenceSettings`: its
        ``pnp`` and ``rgbd`` sections and ``mask_threshold``); ``overrides`` are its leaf names
        (``strategy="f"``, ``mask_threshold=0.7``, ...) or sections (``rgbd=RGBDSettings(...)``) applied over it.
        The RANSAC inlier threshold of a crop is ``pnp.threshold_px`` image pixels (the paper's 2 px), raised to
        ``pnp.threshold_output_px`` network output pixels when those are larger (a coarse output, or a large
        object: a crop of side s at output size n makes each output pixel s / n image pixels wide).
        ``detector``: where ``estimate`` takes boxes from when it is given none.

        ``runtime``: "torch", or "onnxruntime" (torch modules are exported in memory; networks of ONNX files need
        it). ``runtime_threads``: onnxruntime's intra-op threads (default: ``runtime.default_threads()``).
        ``pnp_threads``: PnP of that many instances at once (a thread pool over ``pnp.solve_pose``). ``max_batch``:
        crops per network call. ``models``: meshes by object id, for the RGB-D path's ICP (without an object's
        mesh its depth pose is the 3D-3D RANSAC's). ``output_cache``: network outputs kept by crop (see
        :class:`~hccepose.inference.cache.OutputCache`), consulted before each network call."""
        self.settings = inference_settings(settings, **overrides)
        self.models = dict(models or {})
        self.output_cache = output_cache
        self._surfaces: dict[int, ModelSurface] = {}
        self.runtime = check_runtime(runtime)
        for name, value in (("pnp_threads", pnp_threads), ("max_batch", max_batch)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"must be a positive integer, got {value!r}", field=name)
        self.pnp_threads, self.max_batch = pnp_threads, max_batch
        self._pool: ThreadPoolExecutor | None = None
        if len({n.obj_id for n in networks}) != len(networks):
            raise ValueError("two checkpoints are for the same object id")
        self.device = str(device)
        threads = runtime_threads if runtime_threads is not None else default_threads()
        self.networks = {net.obj_id: _placed(net, runtime, device, threads) for net in networks}
        self.detector: BoxDetector | None = None
        if detector is not None:
            self.set_detector(detector)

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
        pnp = self.settings.pnp
        return max(pnp.threshold_px, pnp.threshold_output_px * crop.side / output_size)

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
        settings = inference_settings(settings, **{k: v for k, v in kwargs.items() if is_setting(k)})
        options = {k: v for k, v in kwargs.items() if not is_setting(k)}
        if isinstance(detector, (str, Path)):
            from hccepose.detect.export import load_detector

            detector = load_detector(detector, device=device)
        networks = load_networks(paths, runtime, device, options.get("runtime_threads") or default_threads())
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
        return [d for d in self.detector.detect(check_image(image_rgb)) if d.obj_id in self.networks]

    def estimate(self, image_rgb: np.ndarray, K: np.ndarray, detections: Sequence[BoxDetection] | None = None,
                 image_mask: bool = True, depth: np.ndarray | None = None,
                 priors: Sequence[tuple[np.ndarray, np.ndarray] | None] | None = None) -> list[PoseEstimate]:
        """Poses for the detections whose object has a network (others are ignored), in detection order. With no
        ``detections``, the estimator's detector gives them (:meth:`detect`). ``depth``: the registered depth
        image (H, W) in mm (0 = no measurement) for the RGB-D path (ValueError when its size is not the
        image's). ``priors``: one pose (R, t) or None per detection, each the PnP's first hypothesis
        (:func:`hccepose.pnp.solve_pose`'s ``prior``; a tracker's predicted pose) and, with depth, the RGB-D
        path's start when the PnP finds no pose."""
        return self.estimate_batch([image_rgb], [K], None if detections is None else [detections], image_mask,
                                   None if depth is None else [depth], None if priors is None else [priors])[0]

    def estimate_batch(self, images: Sequence[np.ndarray], Ks: Sequence[np.ndarray],
                       detections: Sequence[Sequence[BoxDetection] | None] | None = None,
                       image_mask: bool = True, depths: Sequence[np.ndarray | None] | None = None,
                       priors: Sequence[Sequence[tuple[np.ndarray, np.ndarray] | None] | None] | None = None
                       ) -> list[list[PoseEstimate]]:
        """:meth:`estimate` of several images at once: per object, the crops of all images go through its network
        together (at most ``max_batch`` per call), then the PnP of every instance (``pnp_threads`` at a time, a
        call's instances starting while the next call runs).
        ``detections``: one list per image (None, or a None entry: the detector's); ``depths``: one depth image
        (or None) per image. Returns one list per image."""
        images, Ks, dets, depth_list = self._inputs(images, Ks, detections, depths)
        groups = self._groups(dets)
        if any(d is not None for d in depth_list):
            for obj_id in {dets[i][j].obj_id for items in groups.values() for i, j in items}:
                self.surface(obj_id)  # built here, not by the PnP threads
        jobs: list[PnPJob] = []
        pending: list[PnPJob | Future[PoseEstimate]] = []
        for items in groups.values():
            for start in range(0, len(items), self.max_batch):
                chunk = items[start:start + self.max_batch]
                net = self.networks[dets[chunk[0][0]][chunk[0][1]].obj_id]
                ready = self._network_stage(net, images, Ks, dets, chunk, image_mask, depth_list)
                for job in ready:
                    job.prior = _prior(priors, job.image, job.index)
                jobs.extend(ready)
                pending.extend(self._start_pnp(ready))  # with PnP threads: solved while the next network call runs
        out: list[dict[int, PoseEstimate]] = [{} for _ in images]
        for job, est in zip(jobs, (p.result() if isinstance(p, Future) else self._pnp_stage(p) for p in pending)):
            out[job.image][job.index] = est
        return [[o[j] for j in sorted(o)] for o in out]

    def _inputs(self, images: Sequence[np.ndarray], Ks: Sequence[np.ndarray],
                detections: Sequence[Sequence[BoxDetection] | None] | None,
                depths: Sequence[np.ndarray | None] | None
                ) -> tuple[list[np.ndarray], list[np.ndarray], list[list[BoxDetection]], list[np.ndarray | None]]:
        """The checked images, camera matrices and depth images of :meth:`estimate_batch`, and each image's boxes
        (the detector's where none are given)."""
        images = [check_image(im) for im in images]
        Ks = [check_intrinsics(K) for K in Ks]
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
        return images, Ks, dets, depth_list

    def _groups(self, dets: list[list[BoxDetection]]) -> dict[tuple[str, int], list[tuple[int, int]]]:
        """(image, detection) index pairs by network module: one object's, or all objects of a shared network."""
        groups: dict[tuple[str, int], list[tuple[int, int]]] = defaultdict(list)
        for i, image_dets in enumerate(dets):
            for j, det in enumerate(image_dets):
                if det.obj_id in self.networks:
                    net = self.networks[det.obj_id]
                    groups[("object", det.obj_id) if net.head is None else ("shared", id(net.model))].append((i, j))
        return groups

    def _start_pnp(self, jobs: list[PnPJob]) -> list[PnPJob | Future[PoseEstimate]]:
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
        (default: all ``net.head``). With an ``output_cache``, crops it holds are not run again."""
        if self.output_cache is None:
            return self._run_network(net, crops, heads)
        key = self.output_cache.key(net.obj_id, crops, (heads,))
        cached = self.output_cache.get(key)
        if cached is not None:
            return cached[0], cached[1]
        out = self._run_network(net, crops, heads)
        self.output_cache.put(key, out)
        return out

    def _run_network(self, net: ObjectNetwork, crops: np.ndarray, heads: np.ndarray | None
                     ) -> tuple[np.ndarray, np.ndarray]:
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
                       depths: list[np.ndarray | None] | None = None) -> list[PnPJob]:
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
        decoded = self._decode(np.array([n.obj_id for n in nets]), mask_prob, codes)
        t3 = time.perf_counter()
        n = len(items)
        shared = {"crop": (t1 - t0) * 1e3 / n, "network": (t2 - t1) * 1e3 / n, "decode": (t3 - t2) * 1e3 / n}
        return [PnPJob(i, j, o, dets[i][j], crop, Ks[i], images[i].shape[:2] if image_mask else None,
                       decoded[o.obj_id][0], int(decoded[o.obj_id][1][b]), shared,
                       None if depths is None else depths[i])
                for b, ((i, j), crop, o) in enumerate(zip(items, crops, nets))]

    def _decode(self, obj_ids: np.ndarray, mask_prob: np.ndarray, codes: np.ndarray
                ) -> dict[int, tuple[DecodedOutput, np.ndarray]]:
        """Each object's crops of one network call decoded with its box and decode levels: by object id, its
        DecodedOutput and each crop's position in it."""
        decoded: dict[int, tuple[DecodedOutput, np.ndarray]] = {}
        for obj_id in dict.fromkeys(obj_ids.tolist()):
            o = self.networks[obj_id]
            sel = np.flatnonzero(obj_ids == obj_id)
            m, c = (mask_prob, codes) if len(sel) == len(obj_ids) else (mask_prob[sel], codes[sel])
            xyz = decode_codes(c, o.scheme, o.levels, o.info, o.decode_levels, dtype=np.float32)
            position = np.empty(len(obj_ids), dtype=int)
            position[sel] = np.arange(len(sel))
            decoded[obj_id] = (DecodedOutput(mask_prob=m, mask=m >= self.settings.mask_threshold, codes=c,
                                             front_xyz=xyz[:, 0], back_xyz=xyz[:, 1]), position)
        return decoded

    def surface(self, obj_id: int) -> ModelSurface | None:
        """The surface samples ICP aligns for ``obj_id`` (from ``models``, built once), None without its mesh."""
        if obj_id not in self._surfaces and obj_id in self.models:
            self._surfaces[obj_id] = ModelSurface.from_mesh(self.models[obj_id])
        return self._surfaces.get(obj_id)

    def _depth_stage(self, job: PnPJob, grid: np.ndarray, threshold_px: float, R: np.ndarray, t: np.ndarray,
                     success: bool, full_mask: np.ndarray | None):
        """The RGB-D path of one instance (:func:`hccepose.rgbd.solve_pose_rgbd`); a fallback is logged."""
        dec, b, det = job.decoded, job.batch_index, job.detection
        res = solve_pose_rgbd(dec.mask[b], dec.front_xyz[b], grid, job.K, job.depth, job.net.info.diameter, R, t,
                              success, threshold_px, surface=self.surface(det.obj_id), settings=self.settings.rgbd,
                              rng=self.settings.pnp.seed, image_mask=full_mask)
        if res.modality != "rgbd":
            log.warning("object %d, box %s: %s", det.obj_id, [round(v, 1) for v in det.bbox], res.fallback)
        return res

    def _pnp_stage(self, job: PnPJob) -> PoseEstimate:
        net, dec, b, crop, s = job.net, job.decoded, job.batch_index, job.crop, self.settings.pnp
        t4 = time.perf_counter()
        grid, threshold_px = crop_pixel_grid(crop, net.output_size), self.inlier_threshold(crop, net.output_size)
        pnp = solve_pose(dec.mask[b], dec.front_xyz[b], dec.back_xyz[b], grid, job.K, strategy=s.strategy,
                         iterations=s.iterations, threshold_px=threshold_px, rng=s.seed,
                         refine_error=s.refine_error, scoring=s.scoring, min_confidence=s.min_confidence,
                         prior=job.prior)
        t5 = time.perf_counter()
        R, t, success, confidence, modality, fallback, depth_ms = pnp.R, pnp.t, pnp.success, pnp.confidence, \
            "rgb", "", {}
        shape = job.image_shape or (job.depth.shape if job.depth is not None else None)
        full_mask = crop_mask_to_image(dec.mask[b], crop, shape) if shape is not None else None
        if job.depth is not None:
            start = job.prior if job.prior is not None and not is_pose(R, t) else (R, t)  # ICP's warm start
            t6 = time.perf_counter()
            res = self._depth_stage(job, grid, threshold_px, *start, success, full_mask)
            depth_ms = {"depth": (time.perf_counter() - t6) * 1e3}
            if res.modality == "rgbd":
                R, t, success, confidence, modality = res.R, res.t, res.success, res.confidence, "rgbd"
            fallback = res.fallback
        full_mask = full_mask if job.image_shape is not None else None
        det = job.detection
        return PoseEstimate(
            obj_id=det.obj_id, R=R, t=t, score=float(det.score * confidence) if is_pose(R, t) else 0.0,
            success=success, reason=pnp.reason if modality == "rgb" else ("" if success else
            f"depth confidence {confidence:.3f} below {self.settings.rgbd.depth_min_confidence:g}"),
            inliers=pnp.inliers, confidence=confidence,
            detection=det, crop=crop, crop_mask=dec.mask[b], front_xyz=dec.front_xyz[b],
            back_xyz=dec.back_xyz[b], codes=dec.channel_first_codes(b), mask=full_mask,
            timings_ms={**job.shared_ms, "pnp": (t5 - t4) * 1e3, **depth_ms}, modality=modality,
            depth_fallback=fallback,
        )


def _prior(priors, image: int, index: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The prior pose of detection ``index`` of image ``image`` (None without one)."""
    if priors is None or priors[image] is None:
        return None
    return priors[image][index]


def _placed(net: ObjectNetwork, runtime: str, device: str, threads: int | None) -> ObjectNetwork:
    """``net`` ready to run with ``runtime``: a torch module moved to ``device`` (NHWC: faster) in eval mode, or
    exported for onnxruntime; an ONNX network with the torch runtime raises ConfigError."""
    if isinstance(net.model, OnnxPoseNetwork):
        if runtime != "onnxruntime":
            raise ConfigError(f"{net.model.name}: an ONNX network runs with the runtime onnxruntime, not "
                              f"{runtime!r}", field="runtime")
        return net
    if runtime == "onnxruntime":
        return net.to_onnx(threads=threads, device=device)
    import torch

    net.model.to(torch.device(device), memory_format=torch.channels_last).eval()
    return net
