"""Does a training recipe hold up on images another renderer made? The demo's two networks trained on
{raster, mix} and scored on the test splits of both renderers (our rasteriser and Blender's Cycles path tracer,
``synth --renderer cycles``); the recipe chosen on the validation splits only. One JSON object on stdout.

    python benchmarks/domain.py --out /tmp/hccepose-domain [--recipes raster mix] [--iterations 4000]
        [--detector-iterations 1000] [--cycles-train-scenes 10] [--seed 0] [--data-seed 0]

Data (``OUT/data``, each split cached once written): ``raster/`` holds the demo's splits (train_pbr, val, test:
``demo.build_dataset``); ``cycles/`` the same object rendered by Cycles (``--cycles-train-scenes`` train scenes
and the same val / test sizes, other scene ids and seeds; its layouts come from Blender's rigid-body drop, so
they differ from the raster ones). Recipes (training sets of equal image count, each with the val scenes of both
renderers for the run's own validation):

- ``raster``: the raster train scenes (the demo's recipe);
- ``mix``: the first ``train_scenes - cycles_train_scenes`` raster scenes and the Cycles train scenes;
- ``cycles``: the Cycles train scenes only (fewer images; a reference).

Each recipe trains the demo's detector and pose network (``demo.train_box_detector`` / ``demo.train_network``,
its settings and seed) and is scored by ``pipeline.run_scoring`` (the detector's AP, AR with its boxes and
with GT boxes, ADD(-S), RGB-D AR) on ``val`` of both renderers, then on ``test`` of both. ``chosen`` is the
recipe with the best mean val AR over the two renderers, picked before any test score is read. ``drop``:
own renderer's test minus the other's (for ``mix``: raster test minus Cycles test).

``--strategies f`` also scores each recipe's test splits with the front surface's correspondences only (the
paper's f against the method's bfu), from the same boxes (``strategy``).

``--seed`` seeds the trainings (runs under ``OUT/seedS``); the data come from ``--data-seed``, so runs of
several seeds on one ``--out`` share one set of splits.

Needs the ``pbr`` extra (bpy). Recipes are independent: run ``--recipes raster`` and ``--recipes mix`` as
separate jobs (a SLURM array, two machines) on one shared ``--out``; a last run without new work summarises.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

RENDERERS = ("raster", "cycles")
#: scene ids and seed offsets of the Cycles splits (apart from the raster ones: train 0.., test 1000.., val 2000..)
CYCLES_SPLITS = {"train_pbr": (10_000, 30_000), "test": (11_000, 31_000), "val": (12_000, 32_000)}


def log(message: str) -> None:
    print(f"[domain {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


def demo_config(args: argparse.Namespace, out: Path, seed: int):  # noqa: ANN201
    from hccepose.demo import DemoConfig

    return DemoConfig(out=str(out), iterations=args.iterations, detector_iterations=args.detector_iterations,
                      train_scenes=args.train_scenes, val_scenes=args.val_scenes, test_scenes=args.test_scenes,
                      seed=seed, threads=args.threads, progress=False)


def split_done(split_dir: Path) -> bool:
    """Whether synth finished writing this split (its completion record says so)."""
    from hccepose.synth.generate import SPLIT_COMPLETE_FILE

    record = split_dir / SPLIT_COMPLETE_FILE
    return record.is_file() and json.loads(record.read_text()).get("complete") is True


def make_cycles(cfg, obj: str, root: Path, cycles_train_scenes: int, samples: int) -> None:  # noqa: ANN001
    """The Cycles dataset: train / val / test splits of the demo's sizes (train: ``cycles_train_scenes``)."""
    from hccepose.synth import SynthConfig, generate_split

    sizes = {"train_pbr": (cycles_train_scenes, cfg.images_per_scene, cfg.train_distractors),
             "val": (cfg.val_scenes, cfg.test_images_per_scene, cfg.test_distractors),
             "test": (cfg.test_scenes, cfg.test_images_per_scene, cfg.test_distractors)}
    for split, (scenes, per_scene, distractors) in sizes.items():
        if split_done(root / split):
            continue
        first, seed_offset = CYCLES_SPLITS[split]
        log(f"cycles {split}: {scenes} scenes x {per_scene} images")
        generate_split(SynthConfig(out=root, split=split, objects=(obj,), scenes=scenes, images_per_scene=per_scene,
                                   distractors=distractors, seed=cfg.seed + seed_offset, first_scene_id=first,
                                   width=cfg.width, height=cfg.height, renderer="cycles", samples=samples,
                                   workers=1, progress=False, overwrite=(root / split).exists()))


def link_scenes(target: Path, scene_dirs: list[Path]) -> None:
    """``target/SCENE`` -> each scene folder (symlinks; a BOP split with no owner marker)."""
    target.mkdir(parents=True, exist_ok=True)
    for scene in scene_dirs:
        link = target / scene.name
        if not link.exists():
            link.symlink_to(scene.resolve(), target_is_directory=True)


def scenes(split_dir: Path) -> list[Path]:
    return sorted(p for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit())


def recipe_dataset(name: str, data: Path, train_scenes: int, cycles_train_scenes: int) -> Path:
    """The recipe's dataset root: models from the raster dataset, its train scenes, val of both renderers."""
    root = data / f"recipe-{name}"
    raster, cycles = scenes(data / "raster" / "train_pbr"), scenes(data / "cycles" / "train_pbr")
    train = {"raster": raster[:train_scenes], "mix": raster[:train_scenes - cycles_train_scenes] + cycles,
             "cycles": cycles}[name]
    link_scenes(root / "train_pbr", train)
    link_scenes(root / "val", scenes(data / "raster" / "val") + scenes(data / "cycles" / "val"))
    for shared in ("models", "models_eval", "camera.json"):
        if not (root / shared).exists():
            (root / shared).symlink_to((data / "raster" / shared).resolve())
    return root


def headline(scores: dict) -> dict:
    """The figures compared: detector AP, AR (our boxes / GT boxes / RGB-D), ADD(-S) recall at 0.1 d."""
    def get(block: dict | None, *keys: str) -> float | None:
        for key in keys:
            block = block.get(key) if isinstance(block, dict) else None
        return None if block is None else round(float(block), 4)

    return {"detector_AP": get(scores, "detector", "AP"), "AR": get(scores, "bop19", "AR"),
            "AR_oracle": get(scores, "oracle_gt_boxes", "bop19", "AR"), "ADD_S": get(scores, "add_s", "recall_0.1d"),
            "AR_rgbd": get(scores, "rgbd", "bop19", "AR")}


def score(run: Path, dataset: Path, split: str, out: Path, threads: str) -> dict:
    from hccepose.model.checkpoint_files import LAST_CHECKPOINT
    from hccepose.pipeline import ScoreConfig, run_scoring

    scores_file = out / "scores.json"
    if not scores_file.is_file():
        log(f"scoring {run.name} on {dataset.name}/{split}")
        run_scoring(ScoreConfig(dataset=str(dataset), checkpoints=(str(run / "run" / LAST_CHECKPOINT),),
                                detector=str(run / "detector"), out=str(out), split=split, threads=threads,
                                progress=False))
    return headline(json.loads(scores_file.read_text()))


def score_strategy(run: Path, dataset: Path, split: str, scored: Path, strategy: str, threads: str) -> dict:
    """AR (our boxes / GT boxes) and ADD(-S) of the run's networks with the PnP's correspondences from
    ``strategy`` (f, b or bf instead of the method's bfu), from the boxes the bfu scoring in ``scored`` used."""
    from hccepose.evaluate.api import evaluate_results, write_scores
    from hccepose.inference.config import PredictConfig
    from hccepose.inference.predict import predict_split
    from hccepose.model.checkpoint_files import LAST_CHECKPOINT

    out = scored / f"strategy-{strategy}"
    scores_file = out / "scores.json"
    if not scores_file.is_file():
        log(f"scoring {run.name} on {dataset.name}/{split} with strategy {strategy}")
        common = {"dataset": str(dataset), "split": split, "checkpoints": [str(run / "run" / LAST_CHECKPOINT)],
                  "threads": threads, "progress": False, "strategy": strategy, "coords": False}
        runs = {"detections": predict_split(PredictConfig.from_dict({
                    **common, "out": str(out / "predictions"),
                    "detections": str(scored / "detections" / f"{split}.json")})),
                "oracle": predict_split(PredictConfig.from_dict({**common, "out": str(out / "predictions_oracle"),
                                                                 "gt_boxes": True}))}
        scores = {k: evaluate_results(dataset, split, r.results_csv, progress=False) for k, r in runs.items()}
        write_scores(scores_file, {**scores["detections"], "oracle_gt_boxes": scores["oracle"]})
    block = headline(json.loads(scores_file.read_text()))
    return {k: block[k] for k in ("AR", "AR_oracle", "ADD_S")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/hccepose-domain")
    ap.add_argument("--recipes", nargs="+", choices=("raster", "mix", "cycles"), default=["raster", "mix"])
    ap.add_argument("--object", default=None, help="built-in object (default: the demo's)")
    ap.add_argument("--seed", type=int, default=0, help="the trainings' seed")
    ap.add_argument("--data-seed", type=int, default=0, help="the splits' seed (shared by every --seed)")
    ap.add_argument("--iterations", type=int, default=4000, help="pose training steps (the demo's)")
    ap.add_argument("--detector-iterations", type=int, default=1000, help="detector training steps (the demo's)")
    ap.add_argument("--train-scenes", type=int, default=40, help="train scenes of every recipe (the demo's)")
    ap.add_argument("--cycles-train-scenes", type=int, default=10, help="Cycles train scenes (mix: in place of "
                    "as many raster ones)")
    ap.add_argument("--val-scenes", type=int, default=4)
    ap.add_argument("--test-scenes", type=int, default=8)
    ap.add_argument("--samples", type=int, default=2, help="Cycles samples per pixel (denoised)")
    ap.add_argument("--threads", default="2")
    ap.add_argument("--strategies", nargs="*", choices=("f", "b", "bf"), default=[],
                    help="also score each recipe's test splits with these correspondence strategies (the paper's "
                         "strategy ablation; bfu is the method's, scored anyway)")
    args = ap.parse_args()
    result_stream = os.fdopen(os.dup(1), "w")  # the JSON; everything else (Blender's log included) to stderr
    os.dup2(2, 1)
    if args.cycles_train_scenes >= args.train_scenes:
        raise SystemExit("--cycles-train-scenes must be below --train-scenes (mix keeps some raster scenes)")
    from hccepose.demo import build_dataset, default_object, train_box_detector, train_network

    out = Path(args.out)
    data = out / "data"
    obj = args.object or default_object()
    data_cfg, cfg = demo_config(args, out, args.data_seed), demo_config(args, out, args.seed)
    t0 = time.perf_counter()
    log("raster splits (the demo's)")
    build_dataset(data_cfg, obj, data / "raster")
    make_cycles(data_cfg, obj, data / "cycles", args.cycles_train_scenes, args.samples)
    data_s = time.perf_counter() - t0
    results: dict = {}
    for name in args.recipes:
        dataset = recipe_dataset(name, data, args.train_scenes, args.cycles_train_scenes)
        run = out / f"seed{args.seed}" / name
        log(f"recipe {name}: detector ({args.detector_iterations} steps), pose network ({args.iterations} steps)")
        train_box_detector(cfg, dataset, run / "detector")
        train_network(cfg, dataset, run / "run")
        results[name] = {"val": {r: score(run, data / r, "val", run / f"val-{r}", args.threads) for r in RENDERERS}}
    chosen = max(results, key=lambda n: sum(results[n]["val"][r]["AR"] or 0.0 for r in RENDERERS) / len(RENDERERS))
    for name, record in results.items():
        run = out / f"seed{args.seed}" / name
        record["test"] = {r: score(run, data / r, "test", run / f"test-{r}", args.threads) for r in RENDERERS}
        if args.strategies:
            record["strategy"] = {r: {"bfu": {k: record["test"][r][k] for k in ("AR", "AR_oracle", "ADD_S")},
                                      **{st: score_strategy(run, data / r, "test", run / f"test-{r}", st, args.threads)
                                         for st in args.strategies}} for r in RENDERERS}
        own, other = ("cycles", "raster") if name == "cycles" else ("raster", "cycles")
        record["drop"] = {k: None if record["test"][own][k] is None or record["test"][other][k] is None else
                          round(record["test"][own][k] - record["test"][other][k], 4) for k in record["test"][own]}
    print(json.dumps({"object": obj, "seed": args.seed, "data_seed": args.data_seed, "iterations": args.iterations,
                      "detector_iterations": args.detector_iterations, "train_scenes": args.train_scenes,
                      "cycles_train_scenes": args.cycles_train_scenes, "samples": args.samples,
                      "chosen_on_val": chosen, "recipes": results, "data_s": round(data_s, 1),
                      "total_s": round(time.perf_counter() - t0, 1), "cpu_count": os.cpu_count()}, indent=1),
          file=result_stream, flush=True)


if __name__ == "__main__":
    main()
