"""One call from a results CSV (and optional segmentation JSON / coordinate maps) to a scores dict."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from hccepose.bop import (
    BopDataset,
    ImageTarget,
    load_detections,
    load_image_targets,
    load_results_csv,
    load_test_targets,
)
from hccepose.bop.models_dir import load_models_dir
from hccepose.bop.targets import check_targets_exist, is_image_targets_file
from hccepose.core.errors import MissingPathError
from hccepose.core.io import atomic_write_json, atomic_write_text, check_complete, check_plain_name
from hccepose.evaluate.coords import coordinate_accuracy
from hccepose.evaluate.runner import compute_target_errors, default_targets, per_estimate_records, pose_scores


def evaluate_results(
    dataset_root: str | Path,
    split: str,
    results_csv: str | Path,
    segmentation_json: str | Path | None = None,
    coords_dir: str | Path | None = None,
    targets_json: str | Path | None = None,
    with_vsd: bool = True,
    progress: bool = True,
) -> dict:
    """Scores with keys bop19.{AR, AR_VSD, AR_MSSD, AR_MSPD}, add_s.{recall_0.1d, auc}, adi.{...},
    coords.{front_2, ..., back_10}, segm.{AP, AP50, AP75} and bbox.{AP, ..., box_type} (BOP's 2D tasks, of the
    segmentation file's masks and boxes: :func:`scores_2d`), each block also under per_object[obj_id];
    bop24.{mAP_MSSD, mAP_MSPD, bop24_mAP} (the 6D detection task) when ``targets_json`` is a
    test_targets_bop24.json, or without ``targets_json`` when the dataset's test_targets_bop24.json lists this
    split's scenes; plus ``curves`` (recall vs threshold), ``by_visibility`` (AR parts and ADD(-S) recall per
    visib_fract bin) and ``estimates`` (per-estimate errors), which :func:`write_scores` stores beside."""
    start = time.perf_counter()
    check_plain_name(split, "split")
    dataset = BopDataset(dataset_root)
    dataset.split(split)  # the split folder must exist
    check_complete(Path(results_csv).parent, "results")  # a prediction folder must be whole
    if coords_dir is not None:
        if not Path(coords_dir).is_dir():
            raise MissingPathError(f"no such folder: {coords_dir}", field="coords")
        check_complete(Path(coords_dir).parent, "coords")
    if segmentation_json is not None:
        check_complete(Path(segmentation_json).parent, "segmentation")
    results = load_results_csv(results_csv)
    image_targets = _image_targets(dataset, split, targets_json)
    if targets_json and image_targets is None:
        targets = check_targets_exist(load_test_targets(targets_json), dataset.split(split), set(dataset.models_info), str(targets_json))  # noqa: E501
    else:
        targets = default_targets(dataset, split)
    if not targets:
        raise ValueError(f"{dataset_root}: split {split!r} has no evaluation targets")
    errors = compute_target_errors(dataset, split, results, targets, with_vsd=with_vsd, progress=progress)
    scores = pose_scores(errors, with_vsd=with_vsd)
    scores["estimates"] = per_estimate_records(errors)
    if image_targets:
        from hccepose.evaluate.detection6d import bop24_scores, compute_image_errors

        bop24 = bop24_scores(compute_image_errors(dataset, split, results, image_targets))
        scores["bop24"] = {k: bop24[k] for k in ("mAP_MSSD", "mAP_MSPD", "bop24_mAP")}
        for obj, block in bop24["per_object"].items():
            scores["per_object"].setdefault(obj, {})["bop24"] = block
    if coords_dir is not None:
        meshes, infos = load_models_dir(dataset.models_dir)
        coords = coordinate_accuracy(dataset, split, Path(coords_dir), meshes, infos)
        scores["coords"] = coords["overall"]
        for obj, block in coords["per_object"].items():
            scores["per_object"].setdefault(obj, {})["coords"] = block
    if segmentation_json is not None:
        scores.update(scores_2d(dataset, split, load_detections(segmentation_json), targets))
        for key in ("segm", "bbox"):
            for obj, block in scores.get(key, {}).get("per_object", {}).items():
                scores["per_object"].setdefault(obj, {})[key] = {"AP": block["AP"]}
    scores["meta"] = {
        "dataset": str(dataset_root),
        "split": split,
        "results": str(results_csv),
        "estimates": len(results),
        "vsd": with_vsd,
        "eval_seconds": round(time.perf_counter() - start, 3),
    }
    return scores


def scores_2d(dataset: BopDataset, split: str, detections: list, targets: list) -> dict:
    """BOP's 2D segmentation and detection scores of the predicted masks and their boxes on the targets' images
    and objects (:func:`hccepose.evaluate.detections.detection_scores`, the figures ``hccepose detector eval``
    gives for the same file): ``segm`` {AP, AP50, AP75, n_gt, per_object} and ``bbox`` {AP, AP50, AP75,
    box_type "modal", ..., bbox_amodal, bbox_visib}."""
    from hccepose.evaluate.detections import detection_scores

    images = sorted({(t.scene_id, t.im_id) for t in targets})
    two_d = detection_scores(dataset.split(split), detections, images, sorted({t.obj_id for t in targets}),
                             with_segm=True)
    segm = two_d.pop("segm")
    return {"segm": segm, "bbox": two_d}


def _image_targets(dataset: BopDataset, split: str, targets_json: str | Path | None) -> list[ImageTarget] | None:
    """The BOP24 target images: of ``targets_json`` when it is such a file, else (no ``targets_json``) of the
    dataset's test_targets_bop24.json when it lists this split's scenes; None otherwise."""
    if targets_json:
        return load_image_targets(targets_json) if is_image_targets_file(targets_json) else None
    if not (dataset.root / "test_targets_bop24.json").is_file():
        return None
    scene_ids = set(dataset.split(split).scene_ids)
    return [t for t in dataset.image_targets if t.scene_id in scene_ids] or None


def write_scores(path: str | Path, scores: dict) -> None:
    """JSON with NaN written as null (JSON has no NaN), in dicts and lists alike."""

    def clean(value):
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, list):
            return [clean(v) for v in value]
        if isinstance(value, float) and not math.isfinite(value):
            return None
        return value

    path = Path(path)
    main = {k: v for k, v in scores.items() if k != "estimates"}
    if "estimates" in scores:  # first, so that a scores.json never sits beside older per-estimate errors
        lines = [json.dumps(clean(r)) for r in scores["estimates"]]
        atomic_write_text(estimates_path(path), "\n".join(lines) + ("\n" if lines else ""))
    atomic_write_json(path, clean(main))


def estimates_path(scores_path: str | Path) -> Path:
    """Where the per-estimate errors of a scores file live: ``scores.json`` -> ``scores_estimates.jsonl``."""
    p = Path(scores_path)
    return p.with_name(p.stem + "_estimates.jsonl")
