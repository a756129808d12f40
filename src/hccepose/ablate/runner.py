"""Running an ablation: every network of the chosen studies trained once per seed, every inference variant
predicted and scored on the same test split, each step cached on disk and resumable.

``OUT`` holds (all written atomically, every folder carrying the ``.hccepose-owned`` marker):

- ``plan.json``: the settings (the steps per network fixed once, also when ``minutes`` chose them);
- ``networks/NET/seedK/``: one training run (``hccepose train``'s folder: ``last.pt``, ``config.yaml``,
  ``metrics.jsonl``), with ``ablate_key.json`` (the settings it was started with) and ``ablate_done.json``
  (written when it finished);
- ``predictions/NET/VARIANT/seedK/``: ``predictions/`` (``hccepose predict``'s folder), ``scores.json`` (the
  evaluator's scores), ``instances.json`` (per-instance scores, :mod:`.scoring`) and ``ablate_done.json``;
- ``ablation.json``, ``ablation.md`` and ``report/index.html`` (:mod:`.summary`, :mod:`.page`).

A step whose done marker holds the current settings is reused; one with other settings is redone. A training
that stopped after a checkpoint continues from its ``last.pt`` with ``resume`` (without it the run refuses to
start, naming them; ``fresh`` starts over). The work of one (network, seed) -- its training, then its variants'
predictions and scores -- runs in this process one after the other, or, with several devices (every visible
GPU, or ``jobs`` CPU workers), one unit per device at a time in ``python -m hccepose.ablate.worker``
subprocesses. Seeds go in order, so a stopped run has whole seeds first.

Boxes come from the GT (the oracle, default: the arms differ only in the pose stage) or a detection file. The
network scored is ``last.pt`` after the fixed steps: nothing is chosen on the test split (the decode levels
are chosen by the training on its validation split).
"""

from __future__ import annotations

import json
import logging
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from hccepose.ablate.arms import INFERENCES, NETWORKS, STUDIES, parse_studies, units
from hccepose.ablate.layout import (
    DONE_FILE,
    MADE_BY,
    PLAN_FILE,
    STARTED_FILE,
    canonical,
    network_dir,
    prediction_dir,
    prediction_key,
    read_json,
    seed_list,
    train_key,
)
from hccepose.config import setting, validate
from hccepose.core.devices import check_device, resolve_device
from hccepose.core.errors import ConfigError, MissingPathError, RunError
from hccepose.core.io import (
    atomic_write_json,
    check_output_apart,
    check_plain_name,
    ensure_owned_or_new,
    mark_owned,
    remove_owned,
)
from hccepose.core.threads import parse_threads
from hccepose.model.checkpoint_files import LAST_CHECKPOINT
from hccepose.model.names import PRESET_NAMES
from hccepose.train.config import RECIPES

log = logging.getLogger(__name__)

#: the steps of the timing probe of ``minutes`` (the first ``PROBE_SKIP`` are not timed: start-up)
PROBE_STEPS, PROBE_SKIP = 40, 10
#: network outputs an estimator keeps for the next inference variant (bytes)
MEMO_BYTES = 1 << 30


@dataclass(frozen=True)
class AblationConfig:
    """Every setting of one ablation. ``studies`` may be given as ``all`` or a comma-separated string; it is
    kept as the study names in the order of :data:`STUDIES`. With ``checkpoints`` (one given network per seed)
    ``seeds`` becomes their count and ``first_seed`` 0."""

    dataset: str = setting(help="BOP dataset root (models/, the training, validation and scored splits)")
    out: str = setting("ablation", help="output folder")
    obj_id: int = setting(1, help="object")
    studies: tuple[str, ...] = setting(STUDIES, help=f"all, or one or more of {', '.join(STUDIES)} "
                                                     f"(comma-separated)")
    seeds: int = setting(3, help="training seeds per network", min=1)
    first_seed: int = setting(0, help="the first seed")
    recipe: str = setting("paper", help="training recipe: paper (resnet34, 256 px, 8 levels, 50,000 steps; for "
                                        "GPUs) or cpu (lite, 64 px, 4 levels; for a laptop)", choices=tuple(RECIPES))
    preset: str | None = setting(None, help="network preset over the recipe's", choices=PRESET_NAMES)
    input_size: int | None = setting(None, help="network input size over the recipe's", min=1)
    levels: int | None = setting(None, help="code levels over the recipe's", min=1)
    batch_size: int | None = setting(None, help="batch size over the recipe's", min=1)
    iterations: int | None = setting(None, help="training steps per network (default: the recipe's)", min=1)
    minutes: float | None = setting(None, help="instead of iterations, the training time of all networks "
                                               "together: a short timed probe sets the steps per network (the "
                                               "same for every arm)", above=0)
    train_split: str = setting("train_pbr", help="the training split")
    val_split: str | None = setting("val", help="validation during training (the decode levels are chosen there); "
                                                "none: no validation")
    split: str = setting("test", help="the split predicted and scored")
    detections: str | None = setting(None, help="a detection file of the scored split (default: GT boxes, so that "
                                                "the arms differ only in the pose stage)")
    checkpoints: tuple[str, ...] | None = setting(None, help="the strategy study only: run it on these trained "
                                                             "networks (one per seed) instead of training HCCE-h3 "
                                                             "networks")
    device: str = setting("auto", help="auto, cpu, cuda")
    jobs: int | None = setting(None, help="units (a network and seed) run at once, each in its own process "
                                          "(default: one per visible GPU, else 1)", min=1)
    threads: str = setting("auto", help="CPU threads of each training and prediction: a count (repeatable) or auto")
    vsd: bool = setting(True, help="score with VSD (without it AR = mean of MSSD and MSPD)")
    replicates: int = setting(2000, help="bootstrap replicates", min=1)
    resume: bool = setting(False, help="continue trainings that stopped after a checkpoint")
    fresh: bool = setting(False, help="remove the output folder first (only a folder ablate made)")
    progress: bool = setting(False, help="progress bars of training and prediction")
    report_only: bool = setting(False, help="only rewrite ablation.json, ablation.md and the page from what the "
                                            "output folder holds (a stopped or running ablation: the arms and "
                                            "seeds finished so far)")

    def __post_init__(self) -> None:
        """The fields' own limits (:func:`validate`), then the rules between fields (ConfigError naming one);
        ``studies`` and ``checkpoints`` normalised. Files and folders are checked where they are used."""
        object.__setattr__(self, "studies", parse_studies(self.studies))
        validate(self)
        if self.iterations is not None and self.minutes is not None:
            raise ConfigError("not allowed with iterations: give the steps or the time, not both", field="minutes")
        parse_threads(self.threads)  # ConfigError naming threads
        for name in ("train_split", "split") + (("val_split",) if self.val_split else ()):
            check_plain_name(getattr(self, name), name)  # ConfigError naming the split's field
        if self.checkpoints:
            if self.studies != ("strategy",):
                raise ConfigError("only the strategy study runs on given networks (the codec and weighting "
                                  "studies train their arms)", field="checkpoints")
            object.__setattr__(self, "checkpoints", tuple(str(p) for p in self.checkpoints))
            object.__setattr__(self, "seeds", len(self.checkpoints))
            object.__setattr__(self, "first_seed", 0)


def check_inputs(cfg: AblationConfig) -> None:
    """The dataset's folders and the given files exist (MissingPathError naming the setting), before anything is
    written."""
    root = Path(cfg.dataset)
    if not root.is_dir():
        raise MissingPathError(f"no such folder: {cfg.dataset}", field="dataset")
    for name in ("train_split", "split"):
        if not (root / getattr(cfg, name)).is_dir():
            raise MissingPathError(f"{root / getattr(cfg, name)} does not exist", field=name)
    if cfg.val_split and not (root / cfg.val_split).is_dir():
        raise MissingPathError(f"{root / cfg.val_split} does not exist (none: train without validation)",
                               field="val_split")
    if cfg.detections is not None and not Path(cfg.detections).is_file():
        raise MissingPathError(f"no such file: {cfg.detections}", field="detections")
    for path in cfg.checkpoints or ():
        if not Path(path).is_file():
            raise MissingPathError(f"no such checkpoint file: {path}", field="checkpoints")
    if cfg.checkpoints:
        from hccepose.model.checkpoint import load_any_checkpoint

        for path in cfg.checkpoints:
            ckpt = load_any_checkpoint(path)
            ids = list(getattr(ckpt, "obj_ids", None) or [ckpt.obj_id])
            if cfg.obj_id not in ids:
                raise ConfigError(f"{path} is a network of object {', '.join(map(str, ids))}, not of object "
                                  f"{cfg.obj_id} (obj_id)", field="checkpoints")


# ---------------------------------------------------------------------------------------------------- settings


def base_settings(cfg: AblationConfig, iterations: int | None) -> dict[str, Any]:
    """The TrainConfig leaf settings every network shares: the recipe, the scale overrides, the data."""
    from hccepose.train.config import recipe

    settings = recipe(cfg.recipe)
    for name in ("preset", "input_size", "levels", "batch_size"):
        if getattr(cfg, name) is not None:
            settings[name] = getattr(cfg, name)
    if iterations is not None:
        settings["iterations"] = iterations
    settings.update(dataset=str(Path(cfg.dataset).resolve()), obj_id=cfg.obj_id, split=cfg.train_split,
                    val_split=cfg.val_split or None, threads=str(cfg.threads), tensorboard=False,
                    progress=cfg.progress)
    return settings


def train_config(base: dict[str, Any], net: str, seed: int, run_dir: Path, device: str):  # noqa: ANN201
    """The TrainConfig of one network and seed (what differs between networks: :meth:`Network.changes`)."""
    from hccepose.train.config import TrainConfig

    return TrainConfig.from_dict({**base, **NETWORKS[net].changes(), "seed": seed, "out": str(run_dir),
                                  "device": device}, source="ablate")


# ---------------------------------------------------------------------------------------------------- one unit


def _train_stage(tcfg, run_dir: Path, key: dict) -> dict:  # noqa: ANN001
    """Train (or continue, or reuse) one network; returns what happened."""
    from hccepose.train.loop import train

    if read_json(run_dir / DONE_FILE) == key and (run_dir / LAST_CHECKPOINT).is_file():
        return {"cached": True}
    resume = read_json(run_dir / STARTED_FILE) == key and (run_dir / LAST_CHECKPOINT).is_file()
    if not resume:
        remove_owned(run_dir, "ablate: a network folder")
        mark_owned(run_dir, MADE_BY, what="training run")
        atomic_write_json(run_dir / STARTED_FILE, key)
    result = train(tcfg, resume=resume)
    if result.status != "completed":
        raise RunError(f"{run_dir}: training stopped ({result.status}) after {result.steps} steps")
    atomic_write_json(run_dir / DONE_FILE, key)
    return {"cached": False, "resumed": resume, "steps": result.steps, "seconds": round(result.seconds, 1)}


def _predict_stage(cfg: AblationConfig, estimator, checkpoint: Path, pred_dir: Path, variant: str,  # noqa: ANN001
                   device: str) -> dict:
    """Predict the scored split with one inference variant, score it, write the per-instance scores."""
    from hccepose.ablate.scoring import instance_scores
    from hccepose.bop import BopDataset, load_results_csv
    from hccepose.evaluate.api import write_scores
    from hccepose.evaluate.runner import compute_target_errors, default_targets, pose_scores
    from hccepose.inference.config import PredictConfig
    from hccepose.inference.estimator import inference_settings
    from hccepose.inference.predict import predict_split

    remove_owned(pred_dir, "ablate: a prediction folder")
    mark_owned(pred_dir, MADE_BY, what="prediction")
    estimator.settings = inference_settings(None, **INFERENCES[variant].settings())
    t0 = time.perf_counter()
    boxes = {"detections": cfg.detections} if cfg.detections else {"gt_boxes": True}
    pred = predict_split(PredictConfig(dataset=cfg.dataset, split=cfg.split, checkpoints=(str(checkpoint),),
                                       out=pred_dir / "predictions", coords=False, progress=cfg.progress,
                                       threads=cfg.threads, device=device, **boxes), estimator)
    t1 = time.perf_counter()
    dataset = BopDataset(cfg.dataset)
    errors = compute_target_errors(dataset, cfg.split, load_results_csv(pred.results_csv),
                                   default_targets(dataset, cfg.split), with_vsd=cfg.vsd, progress=False)
    scores = pose_scores(errors, with_vsd=cfg.vsd)
    scores["meta"] = {"predict_s": round(t1 - t0, 1), "eval_s": round(time.perf_counter() - t1, 1),
                      "variant": variant, "settings": INFERENCES[variant].settings()}
    write_scores(pred_dir / "scores.json", scores)
    atomic_write_json(pred_dir / "instances.json", instance_scores(errors, with_vsd=cfg.vsd))
    return scores["meta"]


def run_unit(cfg: AblationConfig, base: dict[str, Any], net: str, seed: int, variants: list[str],
             device: str) -> dict:
    """One network and seed: its training, then each variant's prediction and scores (each reused when done)."""
    t0 = time.perf_counter()
    if cfg.checkpoints:  # a given network per seed (the strategy study on networks trained elsewhere)
        checkpoint = Path(cfg.checkpoints[seed - cfg.first_seed]).resolve()
        stat = checkpoint.stat()
        tkey = {"checkpoint": str(checkpoint), "bytes": stat.st_size, "mtime_ns": stat.st_mtime_ns}
        trained = {"given": str(checkpoint)}
    else:
        run_dir = network_dir(cfg.out, net, seed)
        tcfg = train_config(base, net, seed, run_dir, device)
        tkey = train_key(tcfg)
        trained = _train_stage(tcfg, run_dir, tkey)
        checkpoint = run_dir / LAST_CHECKPOINT
    done: dict[str, Any] = {}
    estimator = None
    for variant in variants:
        pred_dir = prediction_dir(cfg.out, net, variant, seed)
        pkey = prediction_key(tkey, variant, cfg.split, cfg.detections, cfg.vsd)
        if read_json(pred_dir / DONE_FILE) == pkey and (pred_dir / "instances.json").is_file():
            done[variant] = {"cached": True}
            continue
        if estimator is None:
            from hccepose.inference.estimator import Estimator, OutputCache

            # the inference variants of one network differ only after the network: it runs once per image
            estimator = Estimator.from_checkpoints([checkpoint], device=device, output_cache=OutputCache(MEMO_BYTES))
        done[variant] = _predict_stage(cfg, estimator, checkpoint, pred_dir, variant, device)
        atomic_write_json(pred_dir / DONE_FILE, pkey)
    return {"network": net, "seed": seed, "device": device, "training": trained, "predictions": done,
            "seconds": round(time.perf_counter() - t0, 1), "status": "done"}


# ---------------------------------------------------------------------------------------------------- the run


def worker_devices(cfg: AblationConfig) -> list[str]:
    """One entry per parallel worker: ``jobs`` of them (CPU workers, or GPUs in turn), by default one per
    visible GPU (the device ``auto`` or ``cuda``) or a single one."""
    import torch

    device = resolve_device(cfg.device)
    gpus = torch.cuda.device_count() if device == "cuda" and torch.cuda.is_available() else 0
    if gpus > 1:
        n = cfg.jobs or gpus
        return [f"cuda:{i % gpus}" for i in range(n)]
    return [device] * (cfg.jobs or 1)


def _probe_seconds_per_step(cfg: AblationConfig, base: dict[str, Any], device: str) -> float:
    """Seconds per training step of the first network, from a short run in a temporary folder."""
    from hccepose.train.loop import train

    with tempfile.TemporaryDirectory(prefix="ablate-probe-", dir=cfg.out) as tmp:
        net = next(iter(units(cfg.studies)))
        probe = {**base, "iterations": PROBE_STEPS, "log_interval": PROBE_SKIP, "val_split": None,
                 "checkpoint_interval": PROBE_STEPS + 1}
        result = train(train_config(probe, net, cfg.first_seed, Path(tmp) / "run", device))
    times = {r["step"]: r["elapsed_s"] for r in result.history if r.get("kind") == "train"}
    if PROBE_SKIP not in times or PROBE_STEPS not in times:
        raise RunError(f"the timing probe of minutes logged no step times ({sorted(times)})")
    return (times[PROBE_STEPS] - times[PROBE_SKIP]) / (PROBE_STEPS - PROBE_SKIP)


def make_plan(cfg: AblationConfig, devices: list[str]) -> dict:
    """plan.json's content: the settings with the steps per network fixed (an earlier plan's steps are kept
    when ``minutes`` and the other settings are the same)."""
    out = Path(cfg.out)
    settings = {k: v for k, v in asdict(cfg).items()
                if k not in ("resume", "fresh", "progress", "jobs", "out", "report_only")}
    settings = canonical(settings)
    work = units(cfg.studies)
    n_trainings = len(work) * cfg.seeds
    earlier = read_json(out / PLAN_FILE)
    if cfg.checkpoints:
        iterations, probe = None, None
    elif cfg.minutes is not None and earlier and earlier.get("settings") == settings:
        iterations, probe = earlier["iterations"], earlier.get("probe")
    elif cfg.minutes is not None:
        seconds = _probe_seconds_per_step(cfg, base_settings(cfg, None), resolve_device(devices[0]))
        parallel = len(devices)
        iterations = max(1, int(cfg.minutes * 60.0 * parallel / (n_trainings * seconds)))
        probe = {"seconds_per_step": round(seconds, 4), "parallel": parallel, "trainings": n_trainings}
        log.info("minutes %g: %.3f s per step, %d trainings on %d workers -> %d steps each", cfg.minutes, seconds,
                 n_trainings, parallel, iterations)
    else:
        iterations, probe = cfg.iterations, None
    base = base_settings(cfg, iterations)
    steps = None if cfg.checkpoints else int(base["iterations"])
    return {"settings": settings, "iterations": steps, "probe": probe, "base": {} if cfg.checkpoints else base,
            "networks": {n: NETWORKS[n].changes() for n in work}, "variants": work, "seeds": seed_list(cfg),
            "devices": devices}


def interrupted_trainings(cfg: AblationConfig, base: dict[str, Any]) -> list[str]:
    """Networks whose training was started with these settings, wrote a checkpoint and did not finish."""
    found: list[str] = []
    if cfg.checkpoints:
        return found
    for seed in seed_list(cfg):
        for net in units(cfg.studies):
            run_dir = network_dir(cfg.out, net, seed)
            key = train_key(train_config(base, net, seed, run_dir, "cpu"))
            if (run_dir / LAST_CHECKPOINT).is_file() and read_json(run_dir / DONE_FILE) != key \
                    and read_json(run_dir / STARTED_FILE) == key:
                found.append(f"{net} seed {seed}")
    return found


def _unit_subprocess(cfg: AblationConfig, base: dict[str, Any], net: str, seed: int, variants: list[str],
                     device: str) -> dict:
    """:func:`run_unit` in ``python -m hccepose.ablate.worker`` on ``device`` (a GPU is made the child's only
    visible one); its last stdout line is the result."""
    env = dict(os.environ)
    child = device
    if device.startswith("cuda:"):
        env["CUDA_VISIBLE_DEVICES"], child = device.split(":", 1)[1], "cuda"
    log_dir = network_dir(cfg.out, net, seed).parent
    log_dir.mkdir(parents=True, exist_ok=True)
    spec = log_dir / f"seed{seed}.request.json"
    atomic_write_json(spec, {"config": asdict(cfg), "base": base, "network": net, "seed": seed,
                             "variants": variants, "device": child})
    with open(log_dir / f"seed{seed}.log", "ab") as stderr:
        proc = subprocess.run([sys.executable, "-m", "hccepose.ablate.worker", str(spec)], env=env,
                              stdout=subprocess.PIPE, stderr=stderr, check=False)
    lines = [line for line in proc.stdout.decode(errors="replace").splitlines() if line.startswith("{")]
    try:
        return {**json.loads(lines[-1]), "device": device}
    except (IndexError, ValueError):
        return {"network": net, "seed": seed, "device": device, "status": "failed",
                "error": f"worker exited with {proc.returncode}; see {log_dir / f'seed{seed}.log'}"}


def run_ablation(cfg: AblationConfig) -> dict:
    """Run (or continue) the ablation ``cfg`` describes; returns the summary (also ``OUT/ablation.json``)."""
    out = Path(cfg.out)
    check_output_apart(out, {"dataset": cfg.dataset, "checkpoints": list(cfg.checkpoints or ()),
                             "detections": cfg.detections}, "out")
    check_inputs(cfg)
    if cfg.report_only:
        plan = read_json(out / PLAN_FILE)
        if plan is None:
            raise MissingPathError(f"{out / PLAN_FILE} not found (no ablation was started there)",
                                   field="report_only")
        return _write_summary(cfg, plan, out, {})
    check_device(cfg.device)
    if cfg.fresh:
        remove_owned(out, "ablate (fresh)", made_by=MADE_BY)  # only what an earlier ablate wrote there
    ensure_owned_or_new(out, MADE_BY, "ablate output folder")
    mark_owned(out, MADE_BY)
    devices = worker_devices(cfg)
    plan = make_plan(cfg, devices)
    base = plan["base"]
    stopped = interrupted_trainings(cfg, base)
    if stopped and not cfg.resume:
        raise ConfigError(f"{out}: {len(stopped)} training run(s) stopped before they finished "
                          f"({', '.join(stopped[:4])}{', ...' if len(stopped) > 4 else ''}); set resume to "
                          f"continue them, or fresh to start over", field="resume")
    atomic_write_json(out / PLAN_FILE, plan)
    work = [(net, seed, variants) for seed in seed_list(cfg) for net, variants in plan["variants"].items()]
    t0 = time.monotonic()
    results: list[dict] = []
    if len(devices) == 1:
        for net, seed, variants in work:
            what = "the given network" if cfg.checkpoints else "train"
            log.info("%s seed %d: %s, then predict %s", net, seed, what, ", ".join(variants))
            try:
                results.append(run_unit(cfg, base, net, seed, variants, devices[0]))
            except (ValueError, OSError, RuntimeError) as exc:  # logged and recorded; the other units go on
                log.error("%s seed %d failed: %s", net, seed, exc)
                results.append({"network": net, "seed": seed, "status": "failed", "error": str(exc)})
    else:
        jobs: queue.Queue = queue.Queue()
        for item in work:
            jobs.put(item)
        lock = threading.Lock()

        def worker(device: str) -> None:
            while True:
                try:
                    net, seed, variants = jobs.get_nowait()
                except queue.Empty:
                    return
                log.info("%s seed %d on %s", net, seed, device)
                r = _unit_subprocess(cfg, base, net, seed, variants, device)
                if r.get("status") != "done":
                    log.error("%s seed %d failed: %s", net, seed, r.get("error"))
                with lock:
                    results.append(r)

        threads = [threading.Thread(target=worker, args=(d,), name=f"ablate-{i}") for i, d in enumerate(devices)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    return _write_summary(cfg, plan, out, {"wall_s": round(time.monotonic() - t0, 1), "units": results,
                                           "devices": devices})


def _write_summary(cfg: AblationConfig, plan: dict, out: Path, run: dict) -> dict:
    from hccepose.ablate.page import write_page
    from hccepose.ablate.summary import summarise_ablation, write_markdown
    from hccepose.evaluate.api import write_scores

    summary = summarise_ablation(cfg, plan, replicates=cfg.replicates)
    summary["run"] = run
    write_scores(out / "ablation.json", summary)  # NaN as null
    write_markdown(summary, out / "ablation.md")
    summary["report"] = str(write_page(summary, out / "report"))
    return summary


__all__ = ["AblationConfig", "MADE_BY", "base_settings", "network_dir", "prediction_dir", "run_ablation",
           "run_unit", "train_config", "train_key", "worker_devices"]

