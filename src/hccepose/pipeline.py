"""Scoring a split the way the demo does, on any dataset: ``hccepose score`` (:func:`run_scoring`).

1. the trained detector on the split's target images -> ``OUT/detections/SPLIT.json`` and its BOP 2D detection
   scores (:func:`detect_and_score`);
2. ``predict`` from those detections (``OUT/predictions``), from GT boxes (the oracle, ``OUT/predictions_oracle``)
   and, where the split has depth images and ``depth`` is on, from the detections with depth (RGB-D,
   ``OUT/predictions_rgbd``) (:func:`predict_three_ways`);
3. ``eval`` of each into ``OUT/scores.json``: the detections' pose scores at the top level, the detector's under
   ``detector`` (AP / AP50 / AP75 of the modal boxes, ``bbox_amodal``, ...), the oracle's under
   ``oracle_gt_boxes``, RGB-D's under ``rgbd``; and the HTML report of all three in ``OUT/report``
   (:func:`evaluate_and_report`).
The demo (:mod:`hccepose.demo`) runs the same three functions after its synthesis and trainings.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from hccepose.config import setting, validate
from hccepose.core.threads import parse_threads

#: the command name in the marker of the output folder (core.io.OWNED_MARKER)
MADE_BY = "hccepose score"


@dataclass(frozen=True)
class ScoreConfig:
    """One scoring run: the dataset and split, the pose networks, the detector and the output folder."""

    dataset: str = setting(help="BOP dataset folder")
    checkpoints: tuple[str, ...] = setting(help="pose checkpoints (files or run folders, e.g. runs/obj1)")
    detector: str = setting(help="detector run folder (RUN/detector.pt) or its file")
    out: str = setting(help="output folder: detections/, predictions*/, scores.json, report/")
    split: str = setting("test", help="split to score (val: to choose settings without touching test)")
    detector_flip: bool = setting(True, help="detect on each image and on its mirror (better boxes, about twice "
                                             "the detector time)")
    depth: bool = setting(True, help="also predict with the depth images (RGB-D), when the split has them")
    device: str = setting("cpu", help="cpu or cuda")
    threads: str = setting("auto", help="CPU threads of predict: auto or a count")
    progress: bool = setting(True, help="show progress bars", flag=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "checkpoints", tuple(os.fspath(c) for c in self.checkpoints))
        validate(self)
        parse_threads(self.threads)


def detect_and_score(dataset: Path, split: str, detector_dir: Path, out_file: Path, device: str = "cpu",
                     flip: bool = True) -> tuple[dict, dict]:
    """The detector on the split's target images -> ``out_file`` (BOP 2023 detections); returns its BOP 2D
    detection scores there (:func:`hccepose.evaluate.detections.detection_scores`) and, apart (timings are not
    scores), its median time per image (ms)."""
    from hccepose.bop import BopDataset, save_detections
    from hccepose.detect.predictor import Detector, detect_split
    from hccepose.evaluate.detections import detection_scores
    from hccepose.evaluate.runner import default_targets

    bop = BopDataset(dataset)
    bop_split = bop.split(split)
    keys = sorted({(t.scene_id, t.im_id) for t in default_targets(bop, split)})
    detector = Detector.from_checkpoint(detector_dir, device=device, flip=flip)
    dets, empty = detect_split(detector, bop_split, keys)
    save_detections(out_file, dets)
    scores = detection_scores(bop_split, dets, keys)
    return {**scores, "images": len(keys), "images_without_detections": empty}, \
        {"median_ms_per_image": median_image_ms(dets)}


def median_image_ms(dets: list) -> float | None:
    """The median detector time per image (each image's detections carry its time) in ms; None without any."""
    per_image = sorted({(d.scene_id, d.image_id): 1e3 * d.time for d in dets}.values())
    return round(per_image[len(per_image) // 2], 1) if per_image else None


def split_has_depth(dataset: Path, split: str) -> bool:
    """True when every scene of the split has a depth folder (what RGB-D prediction needs)."""
    from hccepose.bop import BopDataset

    bop_split = BopDataset(dataset).split(split)
    return all((bop_split.path / f"{s:06d}" / "depth").is_dir() for s in bop_split.scene_ids)


def predict_three_ways(dataset: Path, split: str, checkpoints: list, dets_file: Path, out: Path,
                       device: str = "cpu", progress: bool = True, threads: str = "auto",
                       depth: bool = True) -> dict:
    """``predict`` from the detections (``out/predictions``), from GT boxes (``out/predictions_oracle``) and,
    with ``depth``, from the detections with the depth images (``out/predictions_rgbd``): {"detections",
    "oracle", "rgbd"} -> predict's summary (with ``results_csv`` and ``segmentation_json``)."""
    from hccepose.inference.config import PredictConfig
    from hccepose.inference.predict import predict_split

    common = {"dataset": dataset, "split": split, "checkpoints": checkpoints, "device": device,
              "progress": progress, "threads": threads}
    runs = {"detections": predict_split(PredictConfig(out=out / "predictions", detections=dets_file, **common)),
            "oracle": predict_split(PredictConfig(out=out / "predictions_oracle", gt_boxes=True, **common))}
    if depth:  # RGB-D: the same network and boxes with depth
        runs["rgbd"] = predict_split(PredictConfig(out=out / "predictions_rgbd", detections=dets_file, depth=True,
                                                   **common))
    return runs


def evaluate_and_report(dataset: Path, split: str, runs: dict, detection: dict, scores_path: Path,
                        report_dir: Path, progress: bool = True, with_vsd: bool = True) -> tuple[dict, Path]:
    """``eval`` of each prediction of :func:`predict_three_ways`, one scores.json (the detections' at the top
    level, ``detector``, ``oracle_gt_boxes``, ``rgbd``) and the report of the detections' folder showing all."""
    from hccepose.evaluate.api import evaluate_results, write_scores
    from hccepose.report.page import write_report

    def evaluate(p) -> dict:  # noqa: ANN001
        return evaluate_results(dataset, split, p.results_csv, segmentation_json=p.segmentation_json,
                                coords_dir=Path(p.results_csv).parent / "coords", with_vsd=with_vsd,
                                progress=progress)

    scores = evaluate(runs["detections"])
    scores["detector"] = detection
    scores["oracle_gt_boxes"] = {k: v for k, v in evaluate(runs["oracle"]).items() if k != "estimates"}
    if "rgbd" in runs:
        scores["rgbd"] = {k: v for k, v in evaluate(runs["rgbd"]).items() if k != "estimates"}
    write_scores(scores_path, scores)
    pred_dir = Path(runs["detections"].results_csv).parent
    return scores, write_report(pred_dir, scores_path=scores_path, dataset=dataset, split=split, out_dir=report_dir)


def run_scoring(cfg: ScoreConfig) -> dict:
    """The three steps of the module docstring; returns where everything is and the scores."""
    from hccepose.core.devices import check_device
    from hccepose.core.errors import MissingPathError
    from hccepose.core.io import check_output_apart, check_plain_name, ensure_owned_or_new, mark_owned

    check_device(cfg.device)
    check_plain_name(cfg.split, "split")
    dataset, out = Path(cfg.dataset), Path(cfg.out)
    if not dataset.is_dir():
        raise MissingPathError(f"not a folder: {dataset}", field="dataset")
    if not (dataset / cfg.split).is_dir():
        raise MissingPathError(f"no split folder {dataset / cfg.split}", field="split")
    check_output_apart(out, {"dataset": dataset, "detector": cfg.detector, "checkpoints": list(cfg.checkpoints)},
                       "out")
    ensure_owned_or_new(out, MADE_BY, "score output folder")
    mark_owned(out, MADE_BY)
    dets_file = out / "detections" / f"{cfg.split}.json"
    print(f"[1/3] detecting on the {cfg.split} split -> {dets_file}", flush=True)
    detection, timing = detect_and_score(dataset, cfg.split, Path(cfg.detector), dets_file, cfg.device,
                                         cfg.detector_flip)
    has_depth = split_has_depth(dataset, cfg.split)
    depth = cfg.depth and has_depth
    print(f"[2/3] predicting from the detections, from GT boxes{' and with depth' if depth else ''} -> {out}",
          flush=True)
    runs = predict_three_ways(dataset, cfg.split, list(cfg.checkpoints), dets_file, out, cfg.device, cfg.progress,
                              cfg.threads, depth)
    print("[3/3] evaluating and writing the report", flush=True)
    scores, report = evaluate_and_report(dataset, cfg.split, runs, detection, out / "scores.json", out / "report",
                                         cfg.progress, with_vsd=has_depth)
    return {"detections": str(dets_file), "detection_timing": timing, "scores": str(out / "scores.json"),
            "report": str(report), **{f"predictions_{k}": str(Path(v.results_csv).parent) for k, v in runs.items()},
            "scores_dict": scores}


__all__ = ["MADE_BY", "ScoreConfig", "detect_and_score", "evaluate_and_report", "median_image_ms", "predict_three_ways",
           "run_scoring", "split_has_depth"]
