"""Run the Estimator over a BOP split (or one image) and write what ``hccepose eval`` and the report read:
the BOP results CSV, a COCO segmentation JSON, per-estimate records, coordinate maps and timings
(the file formats are listed in docs/INTERFACES.md).

Boxes per image come from one source: the GT (the oracle), a detection file, or a detector run in the same
process (detector, then the pose networks, image by image; its time is the ``detect`` stage of timings.json).
With a targets file (test_targets_bop19.json), detector and file boxes follow the BOP19 protocol before the
pose stage: per image and object the ``inst_count`` best-scored boxes (:func:`hccepose.detect.select_for_targets`).

With ``depth=True`` each image's ``depth/`` file (times its ``depth_scale``) goes with it into the Estimator's RGB-D
path (ICP with the dataset's ``models/``); the results file's method gets ``-rgbd`` (BOP's RGB-D track is told by
the method name), run.json says ``"modality": "rgbd"`` and counts the estimates that fell back to their RGB pose,
each record says its modality and why it fell back.
"""

from __future__ import annotations

import json
import logging
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hccepose.bop import (
    BopDataset,
    Detection,
    PoseResult,
    TestTarget,
    load_test_targets,
    mask_to_rle,
    results_filename,
    save_detections,
    save_results_csv,
)
from hccepose.bop.coordinate_maps import CoordinateMaps, coordinate_maps_name, save_coordinate_maps
from hccepose.config import InferenceSettings, to_dict
from hccepose.core.geometry import EMPTY_BOX, mask_box
from hccepose.core.io import atomic_write_json, atomic_write_text, check_plain_name, prepare_output_folder
from hccepose.core.threads import ThreadGovernor, parse_threads
from hccepose.detect.boxes import BoxDetection, DetectionFile, DetectionSource, GTBoxes
from hccepose.detect.files import select_for_targets
from hccepose.inference.estimator import STAGES, BoxDetector, Estimator, PoseEstimate
from hccepose.inference.runtime import torch_loaded
from hccepose.model.checkpoint_files import find_checkpoint

# torch is imported by what needs it (a checkpoint, the detector): exported .onnx networks with GT boxes or a
# detection file run without it

log = logging.getLogger(__name__)


@dataclass
class PredictSummary:
    out_dir: Path
    results_csv: Path
    segmentation_json: Path
    n_images: int
    n_estimates: int
    n_failed_images: int
    timings: dict


def _mask_bbox(mask: np.ndarray) -> list[float]:
    """segmentation.json's COCO "bbox" of a mask: floats, and [0, 0, 0, 0] for an empty mask (a COCO box has
    no "no box" value; BOP's -1s would read as a box)."""
    box = mask_box(mask)
    return [0.0, 0.0, 0.0, 0.0] if box == EMPTY_BOX else [float(v) for v in box]


#: the command name in the marker of a prediction folder (core.io.OWNED_MARKER)
MADE_BY = "hccepose predict"
#: the files of a prediction folder besides the results CSV; run.json is written last, with "complete": true
OUTPUT_FILES = ("run.json", "timings.json", "estimates.jsonl", "segmentation.json", "coords")


class PredictionWriter:
    """Collects estimates image by image and writes the output files. The folder is prepared first: the
    files of an earlier predict there are removed (only those, by its marker), a folder holding files of the
    same names that predict did not write is refused; run.json is written last and marks the folder complete."""

    def __init__(self, out_dir: Path, save_coords: bool = True, csv_name: str | None = None,
                 drop_low_confidence: bool = False):
        """``drop_low_confidence``: leave poses below the Estimator's ``min_confidence`` out of the results CSV
        (by default they are written with their low score, ranked below the confident ones; estimates.jsonl
        flags them either way)."""
        self.out_dir = Path(out_dir)
        self.drop_low_confidence = drop_low_confidence
        files = list(OUTPUT_FILES) + ([csv_name] if csv_name else [])
        prepare_output_folder(self.out_dir, MADE_BY, files, "run.json", "predict --out")
        self.save_coords = save_coords
        self.results: list[PoseResult] = []
        self.segmentations: list[Detection] = []
        self.records: list[dict] = []
        self.stage_ms: dict[str, list[float]] = defaultdict(list)
        self._coords_counter: dict[tuple[int, int, int], int] = defaultdict(int)

    def add_image(self, scene_id: int, im_id: int, K: np.ndarray, estimates: Sequence[PoseEstimate],
                  seconds: float, detect_ms: float | None = None) -> None:
        """One image's estimates; ``seconds``: its whole time (detection included); ``detect_ms``: the detector's."""
        self.stage_ms["image"].append(seconds * 1e3)
        if detect_ms is not None:
            self.stage_ms["detect"].append(detect_ms)
        for est in estimates:
            for stage in STAGES:
                self.stage_ms[stage].append(est.timings_ms.get(stage, float("nan")))
            coords_file = None
            if self.save_coords:
                key = (scene_id, im_id, est.obj_id)
                index = self._coords_counter[key]
                self._coords_counter[key] += 1
                coords_file = f"coords/{coordinate_maps_name(scene_id, im_id, est.obj_id, index)}"
                maps = CoordinateMaps(scene_id, im_id, est.obj_id, est.crop_mask, est.front_xyz, est.back_xyz,
                                      est.crop, K)
                save_coordinate_maps(self.out_dir / coords_file, maps, codes=est.codes)
            low_confidence = est.has_pose and not est.success
            if est.success or (low_confidence and not self.drop_low_confidence):
                self.results.append(PoseResult(scene_id, im_id, est.obj_id, est.score, est.R, est.t, seconds))
            if est.mask is not None and est.mask.any():
                self.segmentations.append(Detection(scene_id, im_id, est.obj_id, est.detection.score,
                                                    _mask_bbox(est.mask), mask_to_rle(est.mask), seconds))
            self.records.append({
                "scene_id": scene_id, "im_id": im_id, "obj_id": est.obj_id, "score": est.score,
                "success": est.success, "low_confidence": low_confidence, "reason": est.reason,
                "R": np.asarray(est.R).reshape(-1).tolist() if est.has_pose else None,
                "t": np.asarray(est.t).reshape(-1).tolist() if est.has_pose else None,
                "bbox": list(est.detection.bbox), "det_score": est.detection.score, "source": est.detection.source,
                "inliers": est.inliers, "confidence": est.confidence, "timings_ms": est.timings_ms,
                "coords_file": coords_file, "modality": est.modality, "depth_fallback": est.depth_fallback,
            })

    def timings(self) -> dict:
        out = {}
        for stage, values in self.stage_ms.items():
            arr = np.asarray(values, dtype=float)
            arr = arr[np.isfinite(arr)]
            out[stage] = {"median_ms": float(np.median(arr)) if len(arr) else None,
                          "mean_ms": float(np.mean(arr)) if len(arr) else None}
        return out

    def finish(self, csv_name: str, run_meta: dict, n_failed_images: int = 0) -> PredictSummary:
        csv_path = self.out_dir / csv_name
        if self.save_coords:  # present even when no image had an estimate (eval --coords reads it)
            (self.out_dir / "coords").mkdir(exist_ok=True)
        save_results_csv(csv_path, self.results)
        segm_path = self.out_dir / "segmentation.json"
        save_detections(segm_path, self.segmentations)
        atomic_write_text(self.out_dir / "estimates.jsonl", "".join(json.dumps(r) + "\n" for r in self.records))
        timings = {**self.timings(), "n_images": len(self.stage_ms["image"]), "n_estimates": len(self.records),
                   "n_failed_images": n_failed_images}
        atomic_write_json(self.out_dir / "timings.json", timings)
        # last: the flag that the folder is whole (eval and report refuse a folder without it)
        n_low = sum(r["low_confidence"] for r in self.records)
        atomic_write_json(self.out_dir / "run.json", {**run_meta, "results_csv": csv_name, "low_confidence_estimates":
                                                      n_low, "drop_low_confidence": self.drop_low_confidence,
                                                      "complete": True})
        return PredictSummary(self.out_dir, csv_path, segm_path, timings["n_images"], len(self.records),
                              n_failed_images, timings)


class _DetectorBoxes:
    """A detector as the box source of predict: its boxes of ``obj_ids``, at most ``top_k`` per object."""

    def __init__(self, detector: BoxDetector, obj_ids: Sequence[int], min_score: float = 0.0,
                 top_k: int | None = None):
        self.detector, self.obj_ids, self.min_score, self.top_k = detector, set(obj_ids), min_score, top_k
        self.name = detector.name

    def detections(self, scene_id: int, im_id: int, image: np.ndarray | None = None) -> list[BoxDetection]:
        from hccepose.detect.predictor import keep_top_k_per_object

        dets = [d for d in self.detector.detect(image) if d.obj_id in self.obj_ids and d.score >= self.min_score]
        return keep_top_k_per_object(dets, self.top_k)


def _check_filters(min_score: float | None, top_k: int | None) -> None:
    if min_score is not None and not 0.0 <= min_score <= 1.0:
        raise ValueError(f"--min-score must be in [0, 1], got {min_score}")
    if top_k is not None and (isinstance(top_k, bool) or top_k < 1):
        raise ValueError(f"--top-k must be >= 1, got {top_k}")


def select_bop19(boxes: Sequence[BoxDetection], scene_id: int, im_id: int,
                 targets: Sequence[TestTarget]) -> list[BoxDetection]:
    """The BOP19 protocol on one image's boxes: per object the ``inst_count`` best-scored (objects that are not a
    target of the image are dropped), best first."""
    as_bop = [Detection(scene_id, im_id, b.obj_id, b.score, b.bbox) for b in boxes]
    back = {id(d): b for d, b in zip(as_bop, boxes)}
    kept = [back[id(d)] for d in select_for_targets(as_bop, targets)]
    return sorted(kept, key=lambda b: -b.score)


def expand_checkpoints(paths: Sequence[str | Path]) -> list[Path]:
    """Checkpoint files and run folders as given, except that a folder of per-object runs (``hccepose train
    --obj-ids``: ``obj_XXXXXX/`` subfolders, no checkpoint of its own) becomes each of its runs that holds a
    checkpoint (a warning names the others, and runs whose ``result.json`` does not say they finished)."""
    out: list[Path] = []
    for path in map(Path, paths):
        if not path.is_dir() or find_checkpoint(path) is not None:
            out.append(path)
            continue
        runs = sorted(d for d in path.glob("obj_*") if d.is_dir())
        with_ckpt = [d for d in runs if find_checkpoint(d) is not None]
        if not with_ckpt:
            out.append(path)  # the loader names the folder without checkpoints
            continue
        if len(with_ckpt) < len(runs):
            log.warning("%s: %s hold no checkpoint and are left out", path,
                        ", ".join(d.name for d in runs if d not in with_ckpt))
        for d in with_ckpt:
            result = d / "result.json"  # written by hccepose.train.objects when an object's run ends
            status = json.loads(result.read_text()).get("status") if result.is_file() else None
            if status not in ("completed", "time_budget"):
                log.warning("%s: the run has not finished (status %s); its checkpoint is used as it is", d, status)
        out += with_ckpt
    return out


def predict_split(
    dataset_root: str | Path,
    split: str,
    checkpoints: Sequence[str | Path],
    out_dir: str | Path,
    detections: str | Path | None = None,
    gt_boxes: bool = False,
    targets_json: str | Path | None = None,
    method: str = "hccepose",
    device: str = "cpu",
    strategy: str | None = None,
    save_coords: bool = True,
    max_images: int | None = None,
    progress: bool = True,
    estimator: Estimator | None = None,
    detector: str | Path | BoxDetector | None = None,
    min_score: float | None = None,
    top_k: int | None = None,
    settings: InferenceSettings | None = None,
    threads: str | int | None = "auto",
    runtime: str = "torch",
    pnp_threads: int = 1,
    depth: bool = False,
    drop_low_confidence: bool = False,
) -> PredictSummary:
    """Estimate poses for every target image of a split. Boxes: ``detections`` (a file), ``gt_boxes`` (the oracle)
    or ``detector`` (a detector run folder / checkpoint / object, run here on each image; with none of the three,
    a given ``estimator``'s own detector). ``min_score`` / ``top_k`` (per object and image) filter detector and file
    boxes (the detector's default floor is 0.05, a file's 0), then the BOP19 selection of the targets file.
    ``settings`` / ``strategy``: the Estimator's (when it is built here). ``threads``: a fixed CPU thread count
    (torch's and onnxruntime's), or ``"auto"``: the thread governor (:mod:`hccepose.core.threads`) keeps the faster
    of torch's count and one thread from image to image. ``runtime`` / ``pnp_threads``: the Estimator's (when it is
    built here). ``depth``: the RGB-D path (see the module docstring); an image whose depth cannot be read keeps its
    RGB poses (logged). ``drop_low_confidence``: see :class:`PredictionWriter`."""
    if estimator is not None and detector is None and detections is None and not gt_boxes:
        detector = estimator.detector
    checkpoints = expand_checkpoints(checkpoints)
    if sum((detections is not None, bool(gt_boxes), detector is not None)) != 1:
        raise ValueError("give exactly one box source: detections=FILE, gt_boxes=True or detector=RUN")
    if gt_boxes and (min_score is not None or top_k is not None):
        raise ValueError("--min-score / --top-k filter detector or detection-file boxes, not the --gt-boxes oracle")
    _check_filters(min_score, top_k)
    check_plain_name(split, "--split")
    check_plain_name(method, "--method")
    if depth and "rgbd" not in method.lower():
        method = f"{method}-rgbd"
    if max_images is not None and (isinstance(max_images, bool) or max_images < 1):
        raise ValueError(f"--max-images: must be >= 1 (leave it out for all images), got {max_images}")
    dataset = BopDataset(dataset_root)
    bop_split = dataset.split(split)
    dataset_name = "".join(ch for ch in Path(dataset_root).resolve().name if ch.isalnum()) or "dataset"
    csv_name = results_filename(method, dataset_name, bop_split.split, bop_split.split_type)  # checks --method
    detector_meta: dict = {}
    if isinstance(detector, (str, Path)):
        from hccepose.detect.checkpoint import checkpoint_path
        from hccepose.detect.export import load_detector

        detector_meta = {"detector_checkpoint": str(checkpoint_path(detector))}
        detector = load_detector(detector, device=device, min_score=0.05 if min_score is None else min_score,
                                 top_k=top_k)  # a run folder, detector.pt, or an exported .onnx
    if estimator is None:
        overrides = {} if strategy is None else {"strategy": strategy}
        estimator = Estimator.from_checkpoints(checkpoints, device=device, settings=settings, detector=detector,
                                               runtime=runtime, pnp_threads=pnp_threads,
                                               runtime_threads=parse_threads(threads), **overrides)
    elif detector is not None and detector is not estimator.detector:
        estimator.set_detector(detector)  # the same object-overlap check
    obj_ids = estimator.obj_ids
    if depth:
        _add_models(estimator, dataset.root / "models")
    source: DetectionSource
    if gt_boxes:
        source = GTBoxes(bop_split, obj_ids)
    elif detections is not None:
        source = DetectionFile(detections, obj_ids, min_score=min_score or 0.0, top_k_per_object=top_k)
    else:
        source = _DetectorBoxes(detector, obj_ids, min_score=min_score or 0.0, top_k=top_k)
    images, targets = _target_images(dataset, split, targets_json, obj_ids)
    if not images:
        log.warning("no image of split %s has a target of the checkpoints' objects %s: 0 images to process",
                    split, obj_ids)
    if max_images is not None:
        images = images[:max_images]
    writer = PredictionWriter(Path(out_dir), save_coords=save_coords, csv_name=csv_name,
                              drop_low_confidence=drop_low_confidence)
    governor = _torch_governor(threads)
    failed = empty = 0
    depth_fallbacks = 0
    for scene_id, im_id in tqdm(images, desc="predict", unit="img", disable=not progress):
        scene = bop_split.scene(scene_id)
        start = time.perf_counter()
        try:
            image = scene.read_rgb(im_id)
            K = scene.camera(im_id).K
        except (OSError, ValueError) as exc:  # BopFormatError is a ValueError
            log.warning("skipping scene %d image %d: %s", scene_id, im_id, exc)
            failed += 1
            continue
        t_det = time.perf_counter()
        boxes = source.detections(scene_id, im_id, image)
        detect_ms = (time.perf_counter() - t_det) * 1e3 if isinstance(source, _DetectorBoxes) else None
        if targets is not None and not gt_boxes:
            boxes = select_bop19(boxes, scene_id, im_id, targets.get((scene_id, im_id), []))
        if not boxes:
            empty += 1
            log.info("scene %d image %d: no detections of objects %s (%s): no estimates", scene_id, im_id, obj_ids,
                     source.name)
        depth_mm, depth_error = _read_depth(scene, im_id, image.shape[:2]) if depth and boxes else (None, "")
        estimates = estimator.estimate(image, K, boxes, depth=depth_mm) if boxes else []
        for est in estimates:
            if depth_error:
                est.depth_fallback = depth_error
            depth_fallbacks += depth and est.modality != "rgbd"
        writer.add_image(scene_id, im_id, K, estimates, time.perf_counter() - start, detect_ms)
        if governor is not None:
            governor.step_done()
    if empty:
        log.warning("%d of %d images had no detections (%s): no estimates for them", empty, len(images) - failed,
                    source.name)
    if hasattr(source, "report_unmatched"):
        source.report_unmatched()
    meta = {"method": method, "dataset": str(dataset_root), "split": split, "checkpoints": [str(c) for c in
            checkpoints], "detections": source.name, **detector_meta, "min_score": min_score, "top_k": top_k,
            "bop19_selection": targets is not None and not gt_boxes, "images_without_detections": empty,
            "device": device, "runtime": estimator.runtime, "strategy": estimator.strategy,
            "settings": to_dict(estimator.settings), "obj_ids": obj_ids,
            "scheme": {o: n.scheme for o, n in estimator.networks.items()},
            "levels": {o: n.levels for o, n in estimator.networks.items()}, "torch_threads": _torch_threads(),
            "modality": "rgbd" if depth else "rgb"}
    if depth:
        meta["depth_fallbacks"] = depth_fallbacks
        if depth_fallbacks:
            log.warning("%d estimates kept their RGB pose (their depth could not be used; estimates.jsonl's "
                        "depth_fallback says why)", depth_fallbacks)
    return writer.finish(csv_name, meta, failed)


def _torch_governor(threads: str | int | None) -> ThreadGovernor | None:
    """The governor of torch's threads (``threads``: see :func:`predict_split`); None when this process runs no
    torch (exported networks: their onnxruntime sessions keep the count they were opened with)."""
    fixed = parse_threads(threads)
    if not torch_loaded():
        return None
    import torch

    return ThreadGovernor(fixed=fixed, cores=torch.get_num_threads())


def _torch_threads() -> int | None:
    if not torch_loaded():
        return None
    import torch

    return torch.get_num_threads()


def _read_depth(scene, im_id: int, image_shape: tuple[int, int]) -> tuple[np.ndarray | None, str]:
    """The image's depth (mm), or None and why it cannot be used (logged)."""
    try:
        depth = scene.read_depth(im_id)
        if depth.shape != tuple(image_shape):
            raise ValueError(f"{scene.depth_path(im_id)}: depth image is {depth.shape[1]}x{depth.shape[0]} but the "
                             f"RGB image is {image_shape[1]}x{image_shape[0]}")
    except (OSError, ValueError) as exc:  # BopFormatError is a ValueError
        log.warning("scene %s image %d: depth not used (%s): its RGB poses are kept", scene.name, im_id, exc)
        return None, f"depth not read ({exc}); RGB pose kept"
    return depth, ""


def _add_models(estimator: Estimator, models_dir: Path) -> None:
    """The dataset's meshes of the estimator's objects that it lacks, for the RGB-D path's ICP (logged when
    there are none: the depth poses are then the 3D-3D RANSAC's)."""
    missing = [o for o in estimator.obj_ids if o not in estimator.models]
    if not missing:
        return
    from hccepose.bop.models_dir import find_model_files
    from hccepose.mesh import load_mesh

    files = find_model_files(models_dir) if models_dir.is_dir() else {}
    for obj_id in missing:
        if obj_id in files:
            estimator.models[obj_id] = load_mesh(files[obj_id])
        else:
            log.warning("%s has no mesh of object %d: its RGB-D poses are not refined by ICP", models_dir, obj_id)


def _target_images(dataset: BopDataset, split: str, targets_json: str | Path | None, obj_ids: Sequence[int]
                   ) -> tuple[list[tuple[int, int]], dict[tuple[int, int], list[TestTarget]] | None]:
    """(scene_id, im_id) to process and the targets per image: from a targets file (or the dataset's, when it
    covers this split), else every image of the split and no targets (None)."""
    bop_split = dataset.split(split)
    scene_ids = set(bop_split.scene_ids)
    path = Path(targets_json) if targets_json else dataset.root / "test_targets_bop19.json"
    if path.is_file():
        by_image: dict[tuple[int, int], list[TestTarget]] = defaultdict(list)
        for t in load_test_targets(path):
            if t.obj_id in obj_ids and t.scene_id in scene_ids:
                by_image[(t.scene_id, t.im_id)].append(t)
        if by_image or targets_json:
            return sorted(by_image), dict(by_image)
    return [(s, i) for s in bop_split.scene_ids for i in bop_split.scene(s).image_ids], None


def predict_image(image_path: str | Path, K: np.ndarray, boxes: Sequence[BoxDetection],
                  checkpoints: Sequence[str | Path], out_dir: str | Path, device: str = "cpu",
                  method: str = "hccepose", strategy: str | None = None, save_coords: bool = True,
                  estimator: Estimator | None = None, settings: InferenceSettings | None = None,
                  runtime: str = "torch", pnp_threads: int = 1, drop_low_confidence: bool = False) -> PredictSummary:
    """One image file with given boxes; writes the same files (scene_id = im_id = 0), with the inference
    ``settings`` (``strategy`` over them), the coordinate maps (coords/) unless ``save_coords`` is False and
    ``drop_low_confidence``, as in :func:`predict_split`."""
    from hccepose.bop import read_rgb

    checkpoints = expand_checkpoints(checkpoints)
    check_plain_name(method, "--method")
    csv_name = results_filename(method, "image", "test")
    image = read_rgb(image_path)
    if estimator is None:
        overrides = {} if strategy is None else {"strategy": strategy}
        estimator = Estimator.from_checkpoints(checkpoints, device=device, settings=settings, runtime=runtime,
                                               pnp_threads=pnp_threads, **overrides)
    unknown = sorted({b.obj_id for b in boxes} - set(estimator.obj_ids))
    if unknown:
        log.warning("%d of %d boxes are of objects %s that no checkpoint covers (checkpoints: %s); they are "
                    "ignored", sum(b.obj_id in unknown for b in boxes), len(boxes), unknown, estimator.obj_ids)
    writer = PredictionWriter(Path(out_dir), save_coords=save_coords, csv_name=csv_name,
                              drop_low_confidence=drop_low_confidence)
    start = time.perf_counter()
    estimates = estimator.estimate(image, K, boxes)
    writer.add_image(0, 0, K, estimates, time.perf_counter() - start)
    meta = {"method": method, "image": str(image_path), "checkpoints": [str(c) for c in checkpoints],
            "detections": "given boxes", "device": device, "runtime": estimator.runtime, "strategy": estimator.strategy,
            "settings": to_dict(estimator.settings),
            "obj_ids": estimator.obj_ids, "scheme": {o: n.scheme for o, n in estimator.networks.items()},
            "levels": {o: n.levels for o, n in estimator.networks.items()}}
    return writer.finish(csv_name, meta)


def load_boxes_file(path: str | Path) -> list[BoxDetection]:
    """A JSON list of {obj_id, bbox [x, y, w, h], score?} (or BOP detections with category_id)."""
    try:
        items = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read boxes JSON ({exc})") from exc
    if not isinstance(items, list):
        raise ValueError(f"{path}: boxes file must be a JSON list")
    boxes = []
    for i, item in enumerate(items):
        try:
            obj_id = int(item["obj_id"] if "obj_id" in item else item["category_id"])
            bbox = tuple(float(v) for v in item["bbox"])
            if len(bbox) != 4:
                raise ValueError("bbox must have 4 numbers")
            boxes.append(BoxDetection(obj_id, bbox, float(item.get("score", 1.0)), "given"))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: item {i}: {exc}") from exc
    return boxes
