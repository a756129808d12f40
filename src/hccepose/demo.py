"""``hccepose demo``: the whole of HccePose(BF) on a built-in object, on a laptop CPU, nothing downloaded.

1. ``synth``: a training split (train_pbr) and a held-out test split (other scenes, seed, backgrounds and more
   occluders) of one built-in object, in ``OUT/dataset``;
2. ``train``: the CPU preset network with the real loss and data pipeline, within ``--minutes``, in ``OUT/run``;
3. ``predict`` on the test split with GT boxes (the oracle), ``eval`` (BOP19 AR, ADD(-S), coordinates, segm AP)
   into ``OUT/scores.json``, and the HTML report in ``OUT/report/index.html``.
The dataset and the checkpoint are cached (keyed by the settings that made them); ``--fresh`` rebuilds.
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

log = logging.getLogger(__name__)


@dataclass
class DemoConfig:
    out: str = "hccepose-demo"
    object: str | None = None  # built-in object name; None: the default asymmetric one
    minutes: float = 13.0  # training budget
    train_scenes: int = 40
    test_scenes: int = 8  # 4 scenes leave the scores to a few layouts (two 4-scene splits: ADD(-S) 0.37 and 0.42)
    images_per_scene: int = 15
    test_images_per_scene: int = 10
    width: int = 640
    height: int = 480
    train_distractors: int = 3  # other objects in each scene (occluders)
    test_distractors: int = 5
    placement: str = "resting"  # objects at rest on the table, as physics drops them (synth --placement)
    # training: config.RECIPES["cpu"] (the lite network, 4 levels, batch 32, a warmed-up cosine from lr 6e-3, the
    # code loss on the GT mask, the colour chain on half the crops), within the ``minutes`` budget
    batch_size: int = 32
    workers: int = 2  # synthesis processes
    loader_workers: int = 0  # data loading in the training process: on 2 cores a loader process beside the
    # network's two threads slows both (1-minute runs: 436 steps with 1 worker, 516 with none)
    seed: int = 0
    threads: str = "auto"  # CPU threads of training and predict (core.threads: auto or a count)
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
        if not (isinstance(self.minutes, (int, float)) and math.isfinite(self.minutes) and self.minutes > 0):
            raise ValueError(f"--minutes must be a number > 0, got {self.minutes!r}")
        for name in ("train_scenes", "test_scenes", "images_per_scene", "test_images_per_scene", "batch_size"):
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


#: the command name in the marker of the demo's output folder (core.io.OWNED_MARKER)
MADE_BY = "hccepose demo"


def default_object() -> str:
    from hccepose.synth.objects import DEFAULT_OBJECT

    return DEFAULT_OBJECT


def _cached(marker: Path, key: dict) -> bool:
    return marker.is_file() and json.loads(marker.read_text()) == key


def _mark(marker: Path, key: dict) -> None:
    atomic_write_json(marker, key)


def build_dataset(cfg: DemoConfig, obj: str, dataset: Path) -> dict:
    """Train and test splits of one object; reused when the settings match the cached ones."""
    from hccepose.synth import SynthConfig, generate_split

    key = {"object": obj, "train_scenes": cfg.train_scenes, "test_scenes": cfg.test_scenes,
           "images_per_scene": cfg.images_per_scene, "test_images_per_scene": cfg.test_images_per_scene,
           "width": cfg.width, "height": cfg.height, "seed": cfg.seed, "placement": cfg.placement,
           "train_distractors": cfg.train_distractors, "test_distractors": cfg.test_distractors}
    marker = dataset / "demo_dataset.json"
    if _cached(marker, key):
        return {"cached": True}
    remove_owned(dataset, "demo")  # only a dataset hccepose made (it carries the marker)
    common = {"out": dataset, "objects": (obj,), "width": cfg.width, "height": cfg.height,
              "workers": max(1, cfg.workers), "progress": cfg.progress, "placement": cfg.placement}
    train = generate_split(SynthConfig(split="train_pbr", scenes=cfg.train_scenes,
                                       images_per_scene=cfg.images_per_scene, seed=cfg.seed,
                                       distractors=cfg.train_distractors,
                                       **common))
    # held out: other scene ids and seed, more occluders
    test = generate_split(SynthConfig(split="test", scenes=cfg.test_scenes, images_per_scene=cfg.test_images_per_scene,
                                      seed=cfg.seed + 10_000, distractors=cfg.test_distractors, first_scene_id=1000,
                                      **common))
    _mark(marker, key)
    return {"cached": False, "train": train.as_dict(), "test": test.as_dict()}


def train_network(cfg: DemoConfig, dataset: Path, run_dir: Path) -> dict:
    """The CPU preset on the train split; reused when a finished run with the same settings exists."""
    from hccepose.config import TrainConfig, recipe
    from hccepose.train.loop import train

    settings = {**recipe("cpu"), "batch_size": cfg.batch_size, "minutes": cfg.minutes, "seed": cfg.seed,
                "device": cfg.device, "threads": cfg.threads}
    made_by = dataset / "demo_dataset.json"  # a rebuilt dataset invalidates the run
    key = {"dataset": str(dataset.resolve()), "dataset_settings": json.loads(made_by.read_text()) if made_by.is_file()
           else None, **settings}
    marker = run_dir / "demo_run.json"
    if _cached(marker, key) and (run_dir / "last.pt").is_file():
        return {"cached": True}
    remove_owned(run_dir, "demo")  # only a run folder the demo made
    mark_owned(run_dir, MADE_BY, what="training run")
    result = train(TrainConfig.from_dict({
        **settings, "dataset": str(dataset), "obj_id": 1, "split": "train_pbr", "out": str(run_dir),
        "iterations": 1_000_000, "workers": cfg.loader_workers, "val_split": None, "progress": cfg.progress,
    }, source="demo"))
    _mark(marker, key)
    return {"cached": False, "steps": result.steps, "status": result.status, "seconds": round(result.seconds, 1),
            "final_loss": result.final_loss}


def run_demo(cfg: DemoConfig) -> dict:
    """Run the four stages; returns a summary with the scores and where everything is."""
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
    dataset, run_dir, pred_dir = out / "dataset", out / "run", out / "predictions"
    times = {}
    t0 = time.perf_counter()
    print(f"[1/4] synthetic dataset of '{obj}' -> {dataset}")
    synth = build_dataset(cfg, obj, dataset)
    times["synth_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    print(f"[2/4] training the CPU preset for {cfg.minutes:g} min -> {run_dir}")
    training = train_network(cfg, dataset, run_dir)
    times["train_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    print(f"[3/4] predicting on the held-out test split with GT boxes -> {pred_dir}")
    pred = predict_split(dataset, "test", [run_dir / "last.pt"], pred_dir, gt_boxes=True, device=cfg.device,
                         progress=cfg.progress, threads=cfg.threads)
    times["predict_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    print("[4/4] evaluating and writing the report")
    scores = evaluate_results(dataset, "test", pred.results_csv, segmentation_json=pred.segmentation_json,
                              coords_dir=pred_dir / "coords", progress=cfg.progress)
    scores_path = out / "scores.json"
    write_scores(scores_path, scores)
    report = write_report(pred_dir, scores_path=scores_path, dataset=dataset, split="test", out_dir=out / "report")
    times["eval_report_s"] = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 + \
        resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    summary = {"object": obj, "dataset": str(dataset), "run": str(run_dir), "predictions": str(pred_dir),
               "scores": str(scores_path), "report": str(report), "synth": synth, "training": training,
               "times": {k: round(v, 1) for k, v in times.items()}, "peak_rss_mb_self_plus_max_child": round(peak_mb),
               "config": asdict(cfg)}
    atomic_write_json(out / "demo_summary.json", summary, default=str)
    _print_summary(scores, summary)
    return {**summary, "scores_dict": scores}


def _print_summary(scores: dict, summary: dict) -> None:
    b, a, c, s = scores["bop19"], scores["add_s"], scores.get("coords", {}), scores.get("segm", {})

    def f(v):
        return "n/a" if v is None or v != v else f"{v:.3f}"

    print(f"\nobject {summary['object']}: {scores['targets']} test instances (GT boxes, oracle)")
    print(f"BOP19 AR {f(b.get('AR'))}  (VSD {f(b.get('AR_VSD'))}, MSSD {f(b['AR_MSSD'])}, MSPD {f(b['AR_MSPD'])})")
    adi = scores["adi"]["recall_0.1d"]
    print(f"ADD(-S) recall@0.1d {f(a['recall_0.1d'])}, AUC {f(a['auc'])}; ADD-S recall {f(adi)}")
    print(f"coords within 5% of diameter: front {f(c.get('front_5'))}, back {f(c.get('back_5'))}; "
          f"segmentation AP {f(s.get('AP'))}")
    print(f"report: {summary['report']}  scores: {summary['scores']}  times (s): {summary['times']}")

