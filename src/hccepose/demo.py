"""``hccepose demo``: the whole of HccePose(BF) on a built-in object, on a laptop CPU, nothing downloaded, no
ground truth at prediction time.

1. ``synth``: a training split (train_pbr), a validation split and a held-out test split (other scenes, seeds,
   backgrounds and more occluders) of one built-in object, in ``OUT/dataset``;
2. ``detector train``: our 2D detector (:mod:`hccepose.detect`, the ``cpu`` preset) on train_pbr, in
   ``OUT/detector``;
3. ``train``: the CPU recipe's pose network on train_pbr (validated on ``val``), in ``OUT/run``;
4. the detector on the scored split (``test``; ``score_split="val"`` to choose settings without touching it)
   -> ``OUT/detections/SPLIT.json`` and its COCO box AP;
5. ``predict`` from those detections (``OUT/predictions``) and, for comparison, from GT boxes (the oracle,
   ``OUT/predictions_oracle``), and from the detections with the depth images (RGB-D, ``OUT/predictions_rgbd``);
6. ``eval`` of both into ``OUT/scores.json`` (the detections' scores at the top level, ``detector.AP`` /
   ``AP50`` / ``AP75``, the oracle's scores under ``oracle_gt_boxes``, the RGB-D ones under ``rgbd``) and the
   HTML report in ``OUT/report/index.html``.
Both trainings run a fixed number of steps with a fixed thread count, so a seed gives the same scores on any
load (``minutes`` adds a time budget, ``threads="auto"`` the thread governor: both faster on a busy machine,
neither repeatable). The dataset and the trained networks are cached (keyed by the settings that made them);
``fresh`` rebuilds.
"""

from __future__ import annotations

import json
import logging
import resource
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from hccepose.config import setting, validate
from hccepose.core.devices import check_device
from hccepose.core.io import atomic_write_json, ensure_owned_or_new, mark_owned, remove_owned
from hccepose.core.threads import parse_threads
from hccepose.model.checkpoint_files import LAST_CHECKPOINT
from hccepose.pipeline import detect_and_score, evaluate_and_report, predict_three_ways
from hccepose.synth.generate import MAX_IMAGE_SIDE, RENDERERS
from hccepose.synth.objects import BUILTIN_OBJECTS, DEFAULT_OBJECT
from hccepose.synth.scene import PLACEMENTS

log = logging.getLogger(__name__)

#: the splits the demo can score: the held-out test split (the default, scored once) or the validation split
SCORE_SPLITS = ("test", "val")


@dataclass(frozen=True)
class DemoConfig:
    """Every setting of one demo run. The dataset sizes' defaults fit the 25-minute target."""

    out: str = setting("hccepose-demo", help="output folder")
    object: str | None = setting(None, help="built-in object name (default: the asymmetric demo object)",
                                 choices=tuple(BUILTIN_OBJECTS))
    iterations: int = setting(4000, help="pose training steps (the cpu recipe's network)", min=1)
    detector_iterations: int = setting(1000, help="detector training steps (its cpu preset)", min=1)
    detector_batch_size: int = setting(16, help="detector training batch size", min=1)
    detector_flip: bool = setting(True, help="detect on each image and on its mirror (the Detector's flip); "
                                             "without it half the detector time, lower AP")
    minutes: float | None = setting(None, help="also a time budget for the pose training (stops at the earlier "
                                               "end; the scores then depend on the machine's speed)", above=0)
    train_scenes: int = setting(40, help="scenes of the training split", min=1)
    val_scenes: int = setting(4, help="scenes of the validation split", min=1)
    # 8 test scenes: with 4 the scores depend on a few layouts (benchmarks/RESULTS.md, demo)
    test_scenes: int = setting(8, help="scenes of the test split", min=1)
    images_per_scene: int = setting(15, help="images per training scene", min=1)
    test_images_per_scene: int = setting(10, help="images per test (and validation) scene", min=1)
    width: int = setting(640, help="image width (pixels)", min=32, max=MAX_IMAGE_SIDE)
    height: int = setting(480, help="image height (pixels)", min=32, max=MAX_IMAGE_SIDE)
    train_distractors: int = setting(3, help="other objects (occluders) in each training scene", min=0)
    test_distractors: int = setting(5, help="other objects in each test (and validation) scene", min=0)
    placement: str = setting("resting", help="objects at rest on the table, as physics drops them, or mixed "
                                             "(synth's placement)", choices=PLACEMENTS)
    renderer: str = setting("raster", help="synth's renderer of every split: raster, or cycles (the pbr extra: "
                                           "objects dropped by physics, path traced on the device)",
                            choices=RENDERERS)
    # training: config.RECIPES["cpu"] (the lite network, 4 levels, batch 32, a warmed-up cosine from lr 6e-3, the
    # code loss on the GT mask, the colour chain on half the crops) for ``iterations`` steps
    batch_size: int = setting(32, help="pose training batch size", min=1)
    workers: int = setting(2, help="processes for synthesis", min=0)
    # data loading in the training process: on 2 cores a loader process beside the network's two threads slows
    # both (benchmarks/RESULTS.md, demo)
    loader_workers: int = setting(0, help="data-loading processes while training (0: in the training process)",
                                  min=0)
    score_split: str = setting("test", help="the split predicted and scored: test (held out, scored once) or val "
                                            "(to choose settings)", choices=SCORE_SPLITS)
    seed: int = setting(0, help="random seed")
    # a fixed count repeats to the bit; auto is faster on a busy machine (core.threads), but a thread count that
    # changes changes the rounding
    threads: str = setting("2", help="CPU threads of training and predict: a fixed count (repeatable to the bit) or "
                                     "auto (the faster of torch's count and one, measured while running; not "
                                     "repeatable)")
    device: str = setting("cpu", help="cpu or cuda")
    fresh: bool = setting(False, help="remove the output folder first (only a folder an earlier demo made) and "
                                      "rebuild everything")
    progress: bool = setting(True, help="progress bars")

    def __post_init__(self) -> None:
        """The fields' own limits (:func:`validate`); the thread count's form (ConfigError naming it)."""
        validate(self)
        parse_threads(self.threads)  # ConfigError naming threads


#: the command name in the marker of the demo's output folder (core.io.OWNED_MARKER)
MADE_BY = "hccepose demo"


def default_object() -> str:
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
    if cfg.renderer != "raster":
        key["renderer"] = cfg.renderer  # the raster datasets cached before keep their key
    marker = dataset / "demo_dataset.json"
    if _cached(marker, key):
        return {"cached": True}
    remove_owned(dataset, "demo")  # only a dataset hccepose made (it carries the marker)
    common = {"out": dataset, "objects": (obj,), "width": cfg.width, "height": cfg.height,
              "workers": max(1, cfg.workers), "progress": cfg.progress, "placement": cfg.placement,
              "renderer": cfg.renderer,
              **({"device": "cpu" if cfg.device == "cpu" else "cuda"} if cfg.renderer == "cycles" else {})}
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
    from hccepose.train.config import TrainConfig, recipe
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
    from hccepose.train.config import DetectorTrainConfig
    from hccepose.train.detector import train_detector

    threads = parse_threads(cfg.threads)
    det_cfg = DetectorTrainConfig(dataset=str(dataset), out=str(run_dir), preset="cpu",
                                  iterations=cfg.detector_iterations, batch_size=cfg.detector_batch_size,
                                  seed=cfg.seed, device=cfg.device,
                                  threads=None if threads == "auto" else threads, workers=cfg.loader_workers,
                                  progress=cfg.progress)
    key = {"dataset": str(dataset.resolve()), "dataset_settings": _dataset_key(dataset), **det_cfg.to_dict()}
    return _reuse_or_train(run_dir, key, CHECKPOINT_NAME, lambda: train_detector(det_cfg))


def run_demo(cfg: DemoConfig) -> dict:
    """Run the six stages; returns a summary with the scores and where everything is."""
    check_device(cfg.device)
    out = Path(cfg.out)
    if cfg.fresh:
        remove_owned(out, "demo (fresh)", made_by=MADE_BY)  # only what an earlier demo wrote there
    ensure_owned_or_new(out, MADE_BY, "demo output folder")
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
                                        lambda: detect_and_score(dataset, split, det_dir, dets_file, cfg.device,
                                                                 cfg.detector_flip))
    pred = stage("predict_s", f"[5/6] predicting on the {split} split from the detections -> {pred_dir}, from "
                 f"GT boxes -> {oracle_dir} and with depth", lambda: predict_three_ways(
                     dataset, split, [run_dir / LAST_CHECKPOINT], dets_file, out, cfg.device, cfg.progress,
                     cfg.threads))
    scores_path = out / "scores.json"
    scores, report = stage("eval_report_s", "[6/6] evaluating all three and writing the report",
                           lambda: evaluate_and_report(dataset, split, pred, detection, scores_path, out / "report",
                                                       cfg.progress))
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
