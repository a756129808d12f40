"""``hccepose demo``: the whole of HccePose(BF) on a built-in object, on a laptop CPU, nothing downloaded, no
ground truth at prediction time.

1. ``synth``: a training split (train_pbr), a validation split and a held-out test split (other scenes, seeds,
   backgrounds and more occluders) of one built-in object, in ``OUT/dataset``;
2. ``detector train``: our 2D detector (:mod:`hccepose.detect`, the ``cpu`` preset) on train_pbr, in
   ``OUT/detector``;
3. ``train``: the CPU recipe's pose network on train_pbr (validated on ``val``), in ``OUT/run``;
4. the detector on the scored split (``test``; ``--score-split val`` to choose settings without touching it)
   -> ``OUT/detections/SPLIT.json`` and its COCO box AP;
5. ``predict`` from those detections (``OUT/predictions``) and, for comparison, from GT boxes (the oracle,
   ``OUT/predictions_oracle``), and from the detections with the depth images (RGB-D, ``OUT/predictions_rgbd``);
6. ``eval`` of both into ``OUT/scores.json`` (the detections' scores at the top level, ``detector.AP`` /
   ``AP50`` / ``AP75``, the oracle's scores under ``oracle_gt_boxes``, the RGB-D ones under ``rgbd``) and the
   HTML report in ``OUT/report/index.html``.
Both trainings run a fixed number of steps with a fixed thread count, so a seed gives the same scores on any
load (``--minutes`` adds a time budget, ``--threads auto`` the thread governor: both faster on a busy machine,
neither repeatable). The dataset and the trained networks are cached (keyed by the settings that made them);
``--fresh`` rebuilds.
"""

from __future__ import annotations

import json
import logging
import resource
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from hccepose.core.devices import check_device
from hccepose.core.io import atomic_write_json, ensure_owned_or_new, mark_owned, remove_owned
from hccepose.model.checkpoint_files import LAST_CHECKPOINT

log = logging.getLogger(__name__)

#: the splits the demo can score: the held-out test split (the default, scored once) or the validation split
SCORE_SPLITS = ("test", "val")


@dataclass
class DemoConfig:
    out: str = "hccepose-demo"
    object: str | None = None  # built-in object name; None: the default asymmetric one
    iterations: int = 4000  # pose training steps (the cpu recipe's network)
    detector_iterations: int = 1000  # detector training steps (its cpu preset)
    detector_flip: bool = True  # the detector also sees each image mirrored (Detector's flip)
    minutes: float | None = None  # an optional time budget for the pose training (stops at the earlier end)
    train_scenes: int = 40
    val_scenes: int = 4
    test_scenes: int = 8  # 4 scenes leave the scores to a few layouts (two 4-scene splits: ADD(-S) 0.37 and 0.42)
    images_per_scene: int = 15
    test_images_per_scene: int = 10  # also the validation split's
    width: int = 640
    height: int = 480
    train_distractors: int = 3  # other objects in each scene (occluders)
    test_distractors: int = 5  # also the validation split's
    placement: str = "resting"  # objects at rest on the table, as physics drops them (synth --placement)
    # training: config.RECIPES["cpu"] (the lite network, 4 levels, batch 32, a warmed-up cosine from lr 6e-3, the
    # code loss on the GT mask, the colour chain on half the crops) for ``iterations`` steps
    batch_size: int = 32
    workers: int = 2  # synthesis processes
    loader_workers: int = 0  # data loading in the training process: on 2 cores a loader process beside the
    # network's two threads slows both (1-minute runs: 436 steps with 1 worker, 516 with none)
    score_split: str = "test"
    seed: int = 0
    threads: str = "2"  # CPU threads of both trainings and predict: a fixed count repeats to the bit; auto is
    # faster on a busy machine (core.threads), but a thread count that changes changes the rounding
    device: str = "cpu"
    fresh: bool = False
    progress: bool = True

    def check(self) -> None:
        """Every setting, before anything is written (ValueError naming the flag)."""
        import math

        from hccepose.core.threads import parse_threads
        from hccepose.synth.generate import MAX_IMAGE_SIDE
        from hccepose.synth.objects import BUILTIN_OBJECTS

        parse_threads(self.threads)  # ValueError naming --threads
        if self.minutes is not None and not (isinstance(self.minutes, (int, float)) and math.isfinite(self.minutes)
                                             and self.minutes > 0):
            raise ValueError(f"--minutes must be a number > 0, got {self.minutes!r}")
        for name in ("iterations", "detector_iterations", "train_scenes", "val_scenes", "test_scenes",
                     "images_per_scene", "test_images_per_scene", "batch_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be an integer >= 1, got {value!r}")
        for name in ("workers", "loader_workers"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if not 32 <= value <= MAX_IMAGE_SIDE:
                raise ValueError(f"--{name} must be between 32 and {MAX_IMAGE_SIDE} pixels, got {value}")
        if self.object is not None and self.object not in BUILTIN_OBJECTS:
            raise ValueError(f"--object: unknown built-in object {self.object!r}; choose from "
                             f"{', '.join(BUILTIN_OBJECTS)}")
        if self.score_split not in SCORE_SPLITS:
            raise ValueError(f"--score-split must be one of {', '.join(SCORE_SPLITS)}, got {self.score_split!r}")


#: the command name in the marker of the demo's output folder (core.io.OWNED_MARKER)
MADE_BY = "hccepose demo"


def default_object() -> str:
    from hccepose.synth.objects import DEFAULT_OBJECT

    return DEFAULT_OBJECT


def _cached(marker: Path, key: dict) -> bool:
    return marker.is_file() and json.loads(marker.read_text()) == key


def _mark(marker: Path, key: dict) -> None:
    atomic_write_json(marker, key)


def _dataset_key(dataset: Path) -> dict | None:
    """The settings the cached dataset was made with (a rebuilt dataset invalidates the trained networks)."""
    made_by = dataset / "demo_dataset.json"
    return json.loads(made_by.read_text()) if made_by.is_file() else None


def build_dataset(cfg: DemoConfig, obj: str, dataset: Path) -> dict:
    """Train, validation and test splits of one object; reused when the settings match the cached ones."""
    from hccepose.synth import SynthConfig, generate_split

    key = {"object": obj, "train_scenes": cfg.train_scenes, "val_scenes": cfg.val_scenes,
           "test_scenes": cfg.test_scenes, "images_per_scene": cfg.images_per_scene,
           "test_images_per_scene": cfg.test_images_per_scene, "width": cfg.width, "height": cfg.height,
           "seed": cfg.seed, "placement": cfg.placement, "train_distractors": cfg.train_distractors,
           "test_distractors": cfg.test_distractors}
    marker = dataset / "demo_dataset.json"
    if _cached(marker, key):
        return {"cached": True}
    remove_owned(dataset, "demo")  # only a dataset hccepose made (it carries the marker)
    common = {"out": dataset, "objects": (obj,), "width": cfg.width, "height": cfg.height,
              "workers": max(1, cfg.workers), "progress": cfg.progress, "placement": cfg.placement}
    train = generate_split(SynthConfig(split="train_pbr", scenes=cfg.train_scenes,
                                       images_per_scene=cfg.images_per_scene, seed=cfg.seed,
                                       distractors=cfg.train_distractors, **common))
    # held out: other scene ids and seeds, more occluders; val and test alike but apart
    held_out = {"images_per_scene": cfg.test_images_per_scene, "distractors": cfg.test_distractors, **common}
    val = generate_split(SynthConfig(split="val", scenes=cfg.val_scenes, seed=cfg.seed + 20_000,
                                     first_scene_id=2000, **held_out))
    test = generate_split(SynthConfig(split="test", scenes=cfg.test_scenes, seed=cfg.seed + 10_000,
                                      first_scene_id=1000, **held_out))
    _mark(marker, key)
    return {"cached": False, "train": train.as_dict(), "val": val.as_dict(), "test": test.as_dict()}


def _reuse_or_train(run_dir: Path, key: dict, product: str, train_fn) -> dict:  # noqa: ANN001
    """``train_fn()`` into ``run_dir`` unless a finished run with the same ``key`` left ``product`` there."""
    marker = run_dir / "demo_run.json"
    if _cached(marker, key) and (run_dir / product).is_file():
        return {"cached": True}
    remove_owned(run_dir, "demo")  # only a run folder the demo made
    mark_owned(run_dir, MADE_BY, what="training run")
    result = train_fn()
    _mark(marker, key)
    return {"cached": False, "steps": result.steps, "status": result.status, "seconds": round(result.seconds, 1),
            "final_loss": result.final_loss}


def train_network(cfg: DemoConfig, dataset: Path, run_dir: Path) -> dict:
    """The CPU recipe on the train split for ``cfg.iterations`` steps, validated on ``val``."""
    from hccepose.config import TrainConfig, recipe
    from hccepose.train.loop import train

    settings = {**recipe("cpu"), "batch_size": cfg.batch_size, "iterations": cfg.iterations, "minutes": cfg.minutes,
                "seed": cfg.seed, "device": cfg.device, "threads": cfg.threads}
    key = {"dataset": str(dataset.resolve()), "dataset_settings": _dataset_key(dataset), **settings}
    return _reuse_or_train(run_dir, key, LAST_CHECKPOINT, lambda: train(TrainConfig.from_dict({
        **settings, "dataset": str(dataset), "obj_id": 1, "split": "train_pbr", "out": str(run_dir),
        "workers": cfg.loader_workers, "val_split": "val", "progress": cfg.progress,
    }, source="demo")))


def train_box_detector(cfg: DemoConfig, dataset: Path, run_dir: Path) -> dict:
    """The detector's cpu preset on the train split for ``cfg.detector_iterations`` steps."""
    from hccepose.core.threads import parse_threads
    from hccepose.detect.checkpoint import CHECKPOINT_NAME
    from hccepose.train.detector import DetectorTrainConfig, train_detector

    threads = parse_threads(cfg.threads)
    det_cfg = DetectorTrainConfig(dataset=str(dataset), out=str(run_dir), preset="cpu",
                                  iterations=cfg.detector_iterations, seed=cfg.seed, device=cfg.device,
                                  threads=None if threads == "auto" else threads, workers=cfg.loader_workers,
                                  progress=cfg.progress)
    key = {"dataset": str(dataset.resolve()), "dataset_settings": _dataset_key(dataset), **det_cfg.to_dict()}
    return _reuse_or_train(run_dir, key, CHECKPOINT_NAME, lambda: train_detector(det_cfg))


def detect_and_score(cfg: DemoConfig, dataset: Path, detector_dir: Path, out_file: Path) -> tuple[dict, dict]:
    """The trained detector on the scored split's target images -> ``out_file`` (BOP 2023 detections); returns
    its COCO box AP there and (apart: timings are not scores) its time per image."""
    from hccepose.bop import BopDataset, save_detections
    from hccepose.detect.predictor import Detector, detect_split
    from hccepose.evaluate.detections import coco_box_ap, split_gt_boxes
    from hccepose.evaluate.runner import default_targets

    bop = BopDataset(dataset)
    split = bop.split(cfg.score_split)
    keys = sorted({(t.scene_id, t.im_id) for t in default_targets(bop, cfg.score_split)})
    detector = Detector.from_checkpoint(detector_dir, device=cfg.device, flip=cfg.detector_flip)
    dets, empty = detect_split(detector, split, keys)
    save_detections(out_file, dets)
    scores = coco_box_ap(split_gt_boxes(split, None, 0.1, keys), dets).to_dict()
    return {**scores, "images": len(keys), "images_without_detections": empty}, \
        {"median_ms_per_image": median_image_ms(dets)}


def median_image_ms(dets: list) -> float | None:
    """The median detector time per image (each image's detections carry its time) in ms; None without any."""
    per_image = sorted({(d.scene_id, d.image_id): 1e3 * d.time for d in dets}.values())
    return round(per_image[len(per_image) // 2], 1) if per_image else None


def run_demo(cfg: DemoConfig) -> dict:
    """Run the six stages; returns a summary with the scores and where everything is."""
    from hccepose.evaluate.api import evaluate_results, write_scores
    from hccepose.inference.predict import predict_split
    from hccepose.report.page import write_report

    cfg.check()
    check_device(cfg.device)
    out = Path(cfg.out)
    if cfg.fresh:
        remove_owned(out, "demo --fresh")  # only a folder an earlier demo made
    ensure_owned_or_new(out, MADE_BY, "demo --out")
    mark_owned(out, MADE_BY)
    obj = cfg.object or default_object()
    dataset, det_dir, run_dir = out / "dataset", out / "detector", out / "run"
    pred_dir, oracle_dir, dets_file = out / "predictions", out / "predictions_oracle", \
        out / "detections" / f"{cfg.score_split}.json"
    times: dict[str, float] = {}

    def stage(name: str, message: str, fn):  # noqa: ANN001, ANN202
        print(message)
        t0 = time.perf_counter()
        result = fn()
        times[name] = time.perf_counter() - t0
        return result

    budget = f" (at most {cfg.minutes:g} min)" if cfg.minutes else ""
    synth = stage("synth_s", f"[1/6] synthetic dataset of '{obj}' -> {dataset}",
                  lambda: build_dataset(cfg, obj, dataset))
    detector = stage("detector_train_s", f"[2/6] training the detector for {cfg.detector_iterations} steps -> "
                     f"{det_dir}", lambda: train_box_detector(cfg, dataset, det_dir))
    training = stage("train_s", f"[3/6] training the pose network for {cfg.iterations} steps{budget} -> {run_dir}",
                     lambda: train_network(cfg, dataset, run_dir))
    split = cfg.score_split
    detection, detection_timing = stage("detect_s", f"[4/6] detecting on the {split} split -> {dets_file}",
                      lambda: detect_and_score(cfg, dataset, det_dir, dets_file))
    checkpoints = [run_dir / LAST_CHECKPOINT]
    common = {"device": cfg.device, "progress": cfg.progress, "threads": cfg.threads}
    pred = stage("predict_s", f"[5/6] predicting on the {split} split from the detections -> {pred_dir}, and from "
                 f"GT boxes -> {oracle_dir}",
                 lambda: (predict_split(dataset, split, checkpoints, pred_dir, detections=dets_file, **common),
                          predict_split(dataset, split, checkpoints, oracle_dir, gt_boxes=True, **common),
                          predict_split(dataset, split, checkpoints, out / "predictions_rgbd", detections=dets_file,
                                        depth=True, **common)))  # RGB-D: the same network and boxes with depth

    def evaluate(p) -> dict:  # noqa: ANN001
        return evaluate_results(dataset, split, p.results_csv, segmentation_json=p.segmentation_json,
                                coords_dir=Path(p.results_csv).parent / "coords", progress=cfg.progress)

    def evaluate_and_report() -> tuple[dict, Path]:
        scores = evaluate(pred[0])
        oracle = evaluate(pred[1])
        scores["detector"] = detection
        scores["oracle_gt_boxes"] = {k: v for k, v in oracle.items() if k != "estimates"}
        scores["rgbd"] = {k: v for k, v in evaluate(pred[2]).items() if k != "estimates"}
        write_scores(scores_path, scores)
        return scores, write_report(pred_dir, scores_path=scores_path, dataset=dataset, split=split,
                                    out_dir=out / "report")

    scores_path = out / "scores.json"
    scores, report = stage("eval_report_s", "[6/6] evaluating both and writing the report", evaluate_and_report)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 + \
        resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    summary = {"object": obj, "dataset": str(dataset), "detector": str(det_dir), "run": str(run_dir),
               "predictions": str(pred_dir), "predictions_oracle": str(oracle_dir), "detections": str(dets_file),
               "scores": str(scores_path), "report": str(report), "synth": synth, "detector_training": detector,
               "training": training, "detection_timing": detection_timing,
               "times": {k: round(v, 1) for k, v in times.items()},
               "total_s": round(sum(times.values()), 1), "peak_rss_mb_self_plus_max_child": round(peak_mb),
               "config": asdict(cfg)}
    atomic_write_json(out / "demo_summary.json", summary, default=str)
    _print_summary(scores, summary)
    return {**summary, "scores_dict": scores}


def _print_summary(scores: dict, summary: dict) -> None:
    def f(v):  # noqa: ANN001, ANN202
        return "n/a" if v is None or v != v else f"{v:.3f}"

    def pose_line(block: dict) -> str:
        b, a = block["bop19"], block["add_s"]
        return (f"BOP19 AR {f(b.get('AR'))} (VSD {f(b.get('AR_VSD'))}, MSSD {f(b['AR_MSSD'])}, MSPD "
                f"{f(b['AR_MSPD'])}); ADD(-S) recall@0.1d {f(a['recall_0.1d'])}, AUC {f(a['auc'])}")

    d, c, s = scores["detector"], scores.get("coords", {}), scores.get("segm", {})
    split = summary["config"]["score_split"]
    print(f"\nobject {summary['object']}: {scores['targets']} instances of the {split} split")
    print(f"detector: AP {f(d['AP'])}, AP50 {f(d['AP50'])}, AP75 {f(d['AP75'])}")
    print(f"with the detector's boxes: {pose_line(scores)}")
    print(f"with GT boxes (oracle):    {pose_line(scores['oracle_gt_boxes'])}")
    print(f"with depth (RGB-D, boxes of the detector): {pose_line(scores['rgbd'])}")
    print(f"coords within 5% of diameter: front {f(c.get('front_5'))}, back {f(c.get('back_5'))}; "
          f"segmentation AP {f(s.get('AP'))}")
    print(f"report: {summary['report']}  scores: {summary['scores']}  times (s): {summary['times']}")
