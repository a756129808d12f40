"""Run the Estimator over a BOP split (or one image) and write what ``hccepose eval`` and the report read:
the BOP results CSV, a COCO segmentation JSON, per-estimate records, coordinate maps and timings
(the file formats are listed in docs/INTERFACES.md; the writer is :mod:`hccepose.inference.records`).

:func:`predict_split` takes one :class:`~hccepose.inference.config.PredictConfig` and runs named steps: check the
inputs, open the split, resolve the boxes (:mod:`hccepose.inference.boxes`), build the Estimator, predict image
by image, and finish the run record. Boxes per image come from one source: the GT (the oracle), a detection file,
or a detector run in the same process (detector, then the pose networks, image by image; its time is the
``detect`` stage of timings.json). With a targets file (test_targets_bop19.json), detector and file boxes follow
the BOP19 protocol before the pose stage: per image and object the ``inst_count`` best-scored boxes
(:func:`hccepose.detect.select_for_targets`).

With ``depth`` each image's ``depth/`` file (times its ``depth_scale``) goes with it into the Estimator's RGB-D
path (ICP with the dataset's ``models/``); the results file's method gets ``-rgbd`` (BOP's RGB-D track is told by
the method name), run.json says ``"modality": "rgbd"`` and counts the estimates that fell back to their RGB pose,
each record says its modality and why it fell back.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hccepose.bop import BopDataset, BopSplit, results_filename
from hccepose.config import ConfigError
from hccepose.core.devices import check_device
from hccepose.core.errors import MissingPathError
from hccepose.core.io import check_output_apart
from hccepose.core.threads import ThreadGovernor, parse_threads
from hccepose.detect.boxes import BoxDetection, DetectionSource
from hccepose.inference.boxes import (
    DetectorBoxes,
    box_source,
    given_detector,
    load_boxes_file,
    load_detector_setting,
    select_bop19,
    target_images,
)
from hccepose.inference.config import PredictConfig
from hccepose.inference.estimator import BoxDetector, Estimator, PoseEstimate
from hccepose.inference.records import (
    MADE_BY,
    OUTPUT_FILES,
    PredictionWriter,
    PredictSummary,
    run_metadata,
)
from hccepose.inference.runtime import torch_loaded
from hccepose.model.checkpoint_files import find_checkpoint

# torch is imported by what needs it (a checkpoint, the detector): exported .onnx networks with GT boxes or a
# detection file run without it

__all__ = ["MADE_BY", "OUTPUT_FILES", "PredictConfig", "PredictSummary", "PredictionWriter", "check_inputs",
           "expand_checkpoints", "load_boxes_file", "predict_image", "predict_split", "select_bop19"]

log = logging.getLogger(__name__)

@dataclass
class SplitRun:
    """The split of a run and its results file name."""

    dataset: BopDataset
    split: BopSplit
    csv_name: str


@dataclass
class Tally:
    """What the image loop counts: images that could not be read, images without boxes, estimates whose depth
    was not used."""

    failed: int = 0
    empty: int = 0
    depth_fallbacks: int = 0


def predict_split(cfg: PredictConfig, estimator: Estimator | None = None) -> PredictSummary:
    """Estimate poses for every target image of a split (see the module docstring and :class:`PredictConfig`).
    ``estimator``: use this one (its settings and its detector, when ``cfg`` names no box source) instead of
    building one from ``cfg.checkpoints`` and ``cfg.inference``."""
    check_inputs(cfg, split_mode=True)
    checkpoints = expand_checkpoints(cfg.checkpoints)
    detector = given_detector(cfg, estimator)
    run = open_split(cfg)
    if detector is None:
        detector, detector_meta = load_detector_setting(cfg)
    else:
        detector_meta = {}
    estimator = build_estimator(cfg, checkpoints, detector, estimator)
    if cfg.depth:
        add_models(estimator, run.dataset.root / "models")
    source = box_source(cfg, run.split, estimator.obj_ids, detector)
    images, targets = target_images(run.dataset, cfg.split, cfg.targets, estimator.obj_ids)
    if not images:
        log.warning("no image of split %s has a target of the checkpoints' objects %s: 0 images to process",
                    cfg.split, estimator.obj_ids)
    images = images[:cfg.max_images] if cfg.max_images is not None else images
    writer = PredictionWriter(Path(cfg.out), save_coords=cfg.coords, csv_name=run.csv_name,
                              drop_low_confidence=cfg.drop_low_confidence)
    tally = predict_images(cfg, estimator, source, run.split, images, targets, writer)
    meta = run_metadata(estimator, checkpoints, cfg.results_method(), cfg.device, dataset=cfg.dataset,
                        split=cfg.split, detections=source.name, **detector_meta, min_score=cfg.min_score,
                        top_k=cfg.top_k, bop19_selection=targets is not None and not cfg.gt_boxes,
                        images_without_detections=tally.empty)
    return writer.finish(run.csv_name, finish_record(meta, cfg.depth, tally), tally.failed)


def check_inputs(cfg: PredictConfig, split_mode: bool) -> None:
    """What can be checked before anything is loaded: the output folder is set, the files and folders named
    exist (MissingPathError naming the setting), the device is there; in ``split_mode`` a dataset is set."""
    if not cfg.out:
        raise ConfigError("an output folder is needed", field="out")
    if split_mode and not cfg.dataset:
        raise ConfigError("a BOP dataset folder is needed (split mode)", field="dataset")
    check_device(cfg.device)
    for path in cfg.checkpoints:
        if not Path(path).exists():
            raise MissingPathError(f"no such file or folder: {path}", field="checkpoints")
    if cfg.detector is not None and not Path(cfg.detector).exists():
        raise MissingPathError(f"no such file or folder: {cfg.detector}", field="detector")
    for name in ("detections", "targets"):
        value = getattr(cfg, name)
        if value is not None and not Path(value).is_file():
            raise MissingPathError(f"no such file: {value}", field=name)
    if cfg.dataset is not None and not Path(cfg.dataset).is_dir():
        raise MissingPathError(f"no such folder: {cfg.dataset}", field="dataset")
    check_output_apart(cfg.out, {"dataset": cfg.dataset, "checkpoints": list(cfg.checkpoints),
                                 "detections": cfg.detections, "targets": cfg.targets, "detector": cfg.detector},
                       "out")


def open_split(cfg: PredictConfig) -> SplitRun:
    """The dataset, its split and the results file name (METHOD_DATASET-SPLIT[-TYPE].csv)."""
    dataset = BopDataset(cfg.dataset)
    split = dataset.split(cfg.split)
    dataset_name = "".join(ch for ch in Path(cfg.dataset).resolve().name if ch.isalnum()) or "dataset"
    return SplitRun(dataset, split, results_filename(cfg.results_method(), dataset_name, split.split,
                                                     split.split_type))


def build_estimator(cfg: PredictConfig, checkpoints: Sequence[Path], detector: BoxDetector | None,
                    estimator: Estimator | None) -> Estimator:
    """The Estimator of the run: ``estimator`` (given ``detector`` when it is another one), else one built from
    the checkpoints with the run's inference settings, runtime and threads."""
    if estimator is None:
        return Estimator.from_checkpoints(checkpoints, device=cfg.device, settings=cfg.inference, detector=detector,
                                          runtime=cfg.runtime, pnp_threads=cfg.pnp_threads,
                                          runtime_threads=parse_threads(cfg.threads))
    if detector is not None and detector is not estimator.detector:
        estimator.set_detector(detector)  # the same object-overlap check
    return estimator


def predict_images(cfg: PredictConfig, estimator: Estimator, source: DetectionSource, split: BopSplit,
                   images: Sequence[tuple[int, int]], targets: dict | None, writer: PredictionWriter) -> Tally:
    """Each image through the box source and the Estimator into ``writer`` (the threads governed from image to
    image); returns the counts run.json reports (logged)."""
    governor = torch_governor(cfg.threads)
    tally = Tally()
    for scene_id, im_id in tqdm(images, desc="predict", unit="img", disable=not cfg.progress):
        if predict_one(cfg, estimator, source, split, scene_id, im_id, targets, writer, tally) and governor:
            governor.step_done()
    if tally.empty:
        log.warning("%d of %d images had no detections (%s): no estimates for them", tally.empty,
                    len(images) - tally.failed, source.name)
    if hasattr(source, "report_unmatched"):
        source.report_unmatched()
    return tally


def predict_one(cfg: PredictConfig, estimator: Estimator, source: DetectionSource, split: BopSplit, scene_id: int,
                im_id: int, targets: dict | None, writer: PredictionWriter, tally: Tally) -> bool:
    """One image: read it, its boxes (BOP19-selected with targets), its depth (``cfg.depth``), its estimates into
    ``writer``. False when the image cannot be read (logged, counted)."""
    scene = split.scene(scene_id)
    start = time.perf_counter()
    try:
        image = scene.read_rgb(im_id)
        K = scene.camera(im_id).K
    except (OSError, ValueError) as exc:  # BopFormatError is a ValueError
        log.warning("skipping scene %d image %d: %s", scene_id, im_id, exc)
        tally.failed += 1
        return False
    t_det = time.perf_counter()
    boxes = source.detections(scene_id, im_id, image)
    detect_ms = (time.perf_counter() - t_det) * 1e3 if isinstance(source, DetectorBoxes) else None
    if targets is not None and not cfg.gt_boxes:
        boxes = select_bop19(boxes, scene_id, im_id, targets.get((scene_id, im_id), []))
    if not boxes:
        tally.empty += 1
        log.info("scene %d image %d: no detections of objects %s (%s): no estimates", scene_id, im_id,
                 estimator.obj_ids, source.name)
    depth_mm, depth_error = read_depth(scene, im_id, image.shape[:2]) if cfg.depth and boxes else (None, "")
    estimates = estimator.estimate(image, K, boxes, depth=depth_mm) if boxes else []
    for est in estimates:
        if depth_error:
            est.depth_fallback = depth_error
        tally.depth_fallbacks += cfg.depth and est.modality != "rgbd"
    writer.add_image(scene_id, im_id, K, estimates, time.perf_counter() - start, detect_ms)
    return True


def finish_record(meta: dict, depth: bool, tally: Tally) -> dict:
    """run.json's metadata with the modality and, for a depth run, the count of estimates that kept their RGB
    pose (logged when there are any)."""
    meta = {**meta, "modality": "rgbd" if depth else "rgb"}
    if depth:
        meta["depth_fallbacks"] = tally.depth_fallbacks
        if tally.depth_fallbacks:
            log.warning("%d estimates kept their RGB pose (their depth could not be used; estimates.jsonl's "
                        "depth_fallback says why)", tally.depth_fallbacks)
    return meta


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


def torch_governor(threads: str | int | None) -> ThreadGovernor | None:
    """The governor of torch's threads (``threads``: see :class:`PredictConfig`); None when this process runs no
    torch (exported networks: their onnxruntime sessions keep the count they were opened with)."""
    fixed = parse_threads(threads)
    if not torch_loaded():
        return None
    import torch

    return ThreadGovernor(fixed=fixed, cores=torch.get_num_threads())


def read_depth(scene, im_id: int, image_shape: tuple[int, int]) -> tuple[np.ndarray | None, str]:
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


def add_models(estimator: Estimator, models_dir: Path) -> None:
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


def predict_image(image_path: str | Path, K: np.ndarray, boxes: Sequence[BoxDetection], cfg: PredictConfig,
                  estimator: Estimator | None = None) -> PredictSummary:
    """One image file with given boxes; writes the same files as :func:`predict_split` (scene_id = im_id = 0)
    with ``cfg``'s checkpoints, inference settings, runtime and outputs (its split and box settings are not
    used)."""
    from hccepose.bop import read_rgb

    check_inputs(cfg, split_mode=False)
    checkpoints = expand_checkpoints(cfg.checkpoints)
    csv_name = results_filename(cfg.method, "image", "test")
    image = read_rgb(image_path)
    estimator = build_estimator(cfg, checkpoints, None, estimator)
    unknown = sorted({b.obj_id for b in boxes} - set(estimator.obj_ids))
    if unknown:
        log.warning("%d of %d boxes are of objects %s that no checkpoint covers (checkpoints: %s); they are "
                    "ignored", sum(b.obj_id in unknown for b in boxes), len(boxes), unknown, estimator.obj_ids)
    writer = PredictionWriter(Path(cfg.out), save_coords=cfg.coords, csv_name=csv_name,
                              drop_low_confidence=cfg.drop_low_confidence)
    start = time.perf_counter()
    estimates: list[PoseEstimate] = estimator.estimate(image, K, boxes)
    writer.add_image(0, 0, K, estimates, time.perf_counter() - start)
    return writer.finish(csv_name, run_metadata(estimator, checkpoints, cfg.method, cfg.device, image=str(image_path),
                                                detections="given boxes"))
