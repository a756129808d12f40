"""Run the Estimator over a BOP split (or one image) and write what ``hccepose eval`` and the report read:
the BOP results CSV, a COCO segmentation JSON, per-estimate records, coordinate maps and timings
(the file formats are listed in docs/INTERFACES.md)."""

from __future__ import annotations

import json
import logging
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from hccepose.bop import (
    BopDataset,
    Detection,
    PoseResult,
    load_test_targets,
    mask_to_rle,
    results_filename,
    save_detections,
    write_results_csv,
)
from hccepose.bop.coordinate_maps import CoordinateMaps, coordinate_maps_name, save_coordinate_maps
from hccepose.detect.boxes import BoxDetection, DetectionFile, DetectionSource, GTBoxes
from hccepose.inference.estimator import STAGES, Estimator, PoseEstimate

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
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [0.0, 0.0, 0.0, 0.0]
    return [float(xs.min()), float(ys.min()), float(xs.max() - xs.min()), float(ys.max() - ys.min())]


class PredictionWriter:
    """Collects estimates image by image and writes the output files."""

    def __init__(self, out_dir: Path, save_coords: bool = True):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.save_coords = save_coords
        self.results: list[PoseResult] = []
        self.segmentations: list[Detection] = []
        self.records: list[dict] = []
        self.stage_ms: dict[str, list[float]] = defaultdict(list)
        self._coords_counter: dict[tuple[int, int, int], int] = defaultdict(int)

    def add_image(self, scene_id: int, im_id: int, K: np.ndarray, estimates: Sequence[PoseEstimate],
                  seconds: float) -> None:
        self.stage_ms["image"].append(seconds * 1e3)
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
            if est.success:
                self.results.append(PoseResult(scene_id, im_id, est.obj_id, est.score, est.R, est.t, seconds))
            if est.mask is not None and est.mask.any():
                self.segmentations.append(Detection(scene_id, im_id, est.obj_id, est.detection.score,
                                                    _mask_bbox(est.mask), mask_to_rle(est.mask), seconds))
            self.records.append({
                "scene_id": scene_id, "im_id": im_id, "obj_id": est.obj_id, "score": est.score,
                "success": est.success, "reason": est.reason,
                "R": np.asarray(est.R).reshape(-1).tolist() if est.success else None,
                "t": np.asarray(est.t).reshape(-1).tolist() if est.success else None,
                "bbox": list(est.detection.bbox), "det_score": est.detection.score, "source": est.detection.source,
                "inliers": est.inliers, "confidence": est.confidence, "timings_ms": est.timings_ms,
                "coords_file": coords_file,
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
        write_results_csv(csv_path, self.results)
        segm_path = self.out_dir / "segmentation.json"
        save_detections(segm_path, self.segmentations)
        with open(self.out_dir / "estimates.jsonl", "w") as f:
            for record in self.records:
                f.write(json.dumps(record) + "\n")
        timings = {**self.timings(), "n_images": len(self.stage_ms["image"]), "n_estimates": len(self.records),
                   "n_failed_images": n_failed_images}
        (self.out_dir / "timings.json").write_text(json.dumps(timings, indent=2))
        (self.out_dir / "run.json").write_text(json.dumps({**run_meta, "results_csv": csv_name}, indent=2))
        return PredictSummary(self.out_dir, csv_path, segm_path, timings["n_images"], len(self.records),
                              n_failed_images, timings)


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
    strategy: str = "bfu",
    save_coords: bool = True,
    max_images: int | None = None,
    progress: bool = True,
    estimator: Estimator | None = None,
) -> PredictSummary:
    """Estimate poses for every target image of a split; boxes from a detection file or the GT (oracle)."""
    if (detections is None) == (not gt_boxes):
        raise ValueError("give exactly one box source: detections=FILE or gt_boxes=True")
    dataset = BopDataset(dataset_root)
    bop_split = dataset.split(split)
    estimator = estimator or Estimator.from_checkpoints(checkpoints, device=device, strategy=strategy)
    obj_ids = estimator.obj_ids
    source: DetectionSource = (GTBoxes(bop_split, obj_ids) if gt_boxes else DetectionFile(detections, obj_ids))
    images = _target_images(dataset, split, targets_json, obj_ids)
    if max_images is not None:
        images = images[:max_images]
    writer = PredictionWriter(Path(out_dir), save_coords=save_coords)
    failed = 0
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
        estimates = estimator.estimate(image, K, source.detections(scene_id, im_id, image))
        writer.add_image(scene_id, im_id, K, estimates, time.perf_counter() - start)
    dataset_name = "".join(ch for ch in Path(dataset_root).resolve().name if ch.isalnum()) or "dataset"
    csv_name = results_filename(method, dataset_name, bop_split.split, bop_split.split_type)
    meta = {"method": method, "dataset": str(dataset_root), "split": split, "checkpoints": [str(c) for c in
            checkpoints], "detections": source.name, "device": device, "strategy": strategy, "obj_ids": obj_ids,
            "scheme": {o: n.scheme for o, n in estimator.networks.items()},
            "levels": {o: n.levels for o, n in estimator.networks.items()}, "torch_threads": torch.get_num_threads()}
    return writer.finish(csv_name, meta, failed)


def _target_images(dataset: BopDataset, split: str, targets_json, obj_ids) -> list[tuple[int, int]]:
    """(scene_id, im_id) to process: from a targets file (or the dataset's, when it covers this split), else
    every image of the split."""
    bop_split = dataset.split(split)
    scene_ids = set(bop_split.scene_ids)
    path = Path(targets_json) if targets_json else dataset.root / "test_targets_bop19.json"
    if path.is_file():
        wanted = {(t.scene_id, t.im_id) for t in load_test_targets(path) if t.obj_id in obj_ids
                  and t.scene_id in scene_ids}
        if wanted or targets_json:
            return sorted(wanted)
    return [(s, i) for s in bop_split.scene_ids for i in bop_split.scene(s).image_ids]


def predict_image(image_path: str | Path, K: np.ndarray, boxes: Sequence[BoxDetection],
                  checkpoints: Sequence[str | Path], out_dir: str | Path, device: str = "cpu",
                  method: str = "hccepose") -> PredictSummary:
    """One image file with given boxes; writes the same files (scene_id = im_id = 0)."""
    from hccepose.bop import read_rgb

    estimator = Estimator.from_checkpoints(checkpoints, device=device)
    image = read_rgb(image_path)
    writer = PredictionWriter(Path(out_dir))
    start = time.perf_counter()
    estimates = estimator.estimate(image, K, boxes)
    writer.add_image(0, 0, K, estimates, time.perf_counter() - start)
    meta = {"method": method, "image": str(image_path), "checkpoints": [str(c) for c in checkpoints],
            "detections": "given boxes", "device": device}
    return writer.finish(results_filename(method, "image", "test"), meta)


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
