"""The files of a prediction folder: :class:`PredictionWriter` collects the estimates image by image and writes
the BOP results CSV, segmentation.json, estimates.jsonl, timings.json, the coordinate maps and, last, run.json
(:func:`run_metadata`, built once for a split or an image)."""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hccepose.bop import Detection, PoseResult, mask_to_rle, save_detections, save_results_csv
from hccepose.bop.coordinate_maps import CoordinateMaps, coordinate_maps_name, save_coordinate_maps
from hccepose.core.geometry import EMPTY_BOX, mask_box
from hccepose.core.io import atomic_write_json, atomic_write_text, prepare_output_folder
from hccepose.inference.estimator import STAGES, Estimator, PoseEstimate
from hccepose.inference.runtime import torch_loaded

#: the command name in the marker of a prediction folder (core.io.OWNED_MARKER)
MADE_BY = "hccepose predict"
#: the files of a prediction folder besides the results CSV; run.json is written last, with "complete": true
OUTPUT_FILES = ("run.json", "timings.json", "estimates.jsonl", "segmentation.json", "coords")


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


def run_metadata(estimator: Estimator, checkpoints: Sequence[str | Path], method: str, device: str,
                 **fields: Any) -> dict[str, Any]:
    """run.json's description of a prediction: ``method``, the checkpoints, ``fields`` (what the boxes were,
    the dataset, ...), then the estimator's runtime, its settings (one flat mapping), objects and codes, and
    torch's thread count (None when this process runs no torch)."""
    return {"method": method, "checkpoints": [str(c) for c in checkpoints], **fields, "device": device,
            "runtime": estimator.runtime, "strategy": estimator.settings.pnp.strategy,
            "settings": estimator.settings.to_flat(), "obj_ids": estimator.obj_ids,
            "scheme": {o: n.scheme for o, n in estimator.networks.items()},
            "levels": {o: n.levels for o, n in estimator.networks.items()}, "torch_threads": torch_threads()}


def torch_threads() -> int | None:
    """torch's intra-op thread count, None when this process has not imported torch."""
    if not torch_loaded():
        return None
    import torch

    return torch.get_num_threads()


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
        prepare_output_folder(self.out_dir, MADE_BY, files, "run.json", "out")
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
            coords_file = self._save_coords(scene_id, im_id, K, est) if self.save_coords else None
            low_confidence = est.has_pose and not est.success
            if est.success or (low_confidence and not self.drop_low_confidence):
                self.results.append(PoseResult(scene_id, im_id, est.obj_id, est.score, est.R, est.t, seconds))
            if est.mask is not None and est.mask.any():
                self.segmentations.append(Detection(scene_id, im_id, est.obj_id, est.detection.score,
                                                    _mask_bbox(est.mask), mask_to_rle(est.mask), seconds))
            self.records.append(estimate_record(scene_id, im_id, est, low_confidence, coords_file))

    def _save_coords(self, scene_id: int, im_id: int, K: np.ndarray, est: PoseEstimate) -> str:
        """One estimate's coordinate maps under coords/; returns the file's path in the folder."""
        key = (scene_id, im_id, est.obj_id)
        index = self._coords_counter[key]
        self._coords_counter[key] += 1
        coords_file = f"coords/{coordinate_maps_name(scene_id, im_id, est.obj_id, index)}"
        maps = CoordinateMaps(scene_id, im_id, est.obj_id, est.crop_mask, est.front_xyz, est.back_xyz, est.crop, K)
        save_coordinate_maps(self.out_dir / coords_file, maps, codes=est.codes)
        return coords_file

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


def estimate_record(scene_id: int, im_id: int, est: PoseEstimate, low_confidence: bool,
                    coords_file: str | None) -> dict[str, Any]:
    """One line of estimates.jsonl."""
    return {
        "scene_id": scene_id, "im_id": im_id, "obj_id": est.obj_id, "score": est.score,
        "success": est.success, "low_confidence": low_confidence, "reason": est.reason,
        "R": np.asarray(est.R).reshape(-1).tolist() if est.has_pose else None,
        "t": np.asarray(est.t).reshape(-1).tolist() if est.has_pose else None,
        "bbox": list(est.detection.bbox), "det_score": est.detection.score, "source": est.detection.source,
        "inliers": est.inliers, "confidence": est.confidence, "timings_ms": est.timings_ms,
        "coords_file": coords_file, "modality": est.modality, "depth_fallback": est.depth_fallback,
    }
