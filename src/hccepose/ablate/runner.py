"""Running an ablation: every network of the chosen studies trained once per seed, every inference variant
predicted and scored on the same test split, each step cached on disk and resumable.

``OUT`` holds (all written atomically, every folder carrying the ``.hccepose-owned`` marker):

- ``plan.json``: the settings (the steps per network fixed once, also when ``--minutes`` chose them);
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

import hashlib
import json
import logging
import math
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

import numpy as np

from hccepose.ablate.arms import INFERENCES, NETWORKS, STUDIES, parse_studies, units
from hccepose.core.errors import RunError
from hccepose.core.io import atomic_write_json, ensure_owned_or_new, mark_owned, remove_owned
from hccepose.model.checkpoint_files import LAST_CHECKPOINT

log = logging.getLogger(__name__)

MADE_BY = "hccepose ablate"
PLAN_FILE = "plan.json"
STARTED_FILE = "ablate_key.json"
DONE_FILE = "ablate_done.json"
#: the steps of the timing probe of ``--minutes`` (the first ``PROBE_SKIP`` are not timed: start-up)
PROBE_STEPS, PROBE_SKIP = 40, 10
#: network outputs an estimator keeps for the next inference variant (bytes)
MEMO_BYTES = 1 << 30


@dataclass
class AblationConfig:
    """Every setting of one ablation (the CLI's flags)."""

    dataset: str
    out: str = "ablation"
    obj_id: int = 1
    studies: tuple[str, ...] = STUDIES
    seeds: int = 3
    first_seed: int = 0
    recipe: str = "paper"  # the training recipe (config.RECIPES): paper (the defaults, for GPUs) or cpu
    preset: str | None = None  # network preset over the recipe's
    input_size: int | None = None
    levels: int | None = None
    batch_size: int | None = None
    iterations: int | None = None  # steps per network (default: the recipe's)
    minutes: float | None = None  # or: the training time of all networks together; the steps follow from a probe
    train_split: str = "train_pbr"
    val_split: str | None = "val"  # validation (decode levels, best.pt) during training; None: none
    split: str = "test"  # the scored split
    detections: str | None = None  # a detection file for the scored split; None: GT boxes
    checkpoints: tuple[str, ...] | None = None  # strategy study only: given networks (one per "seed"), not trained
    device: str = "auto"
    jobs: int | None = None  # parallel units (default: one per visible GPU, else 1)
    threads: str = "auto"  # CPU threads of each training and prediction
    vsd: bool = True
    replicates: int = 2000
    resume: bool = False
    fresh: bool = False
    progress: bool = False
    report_only: bool = False  # only (re)write ablation.json / .md / the page from what OUT holds

    def check(self) -> None:
        """The settings, before anything is written (ValueError naming the flag)."""
        from hccepose.config import RECIPES
        from hccepose.core.io import check_plain_name
        from hccepose.core.threads import parse_threads

        self.studies = parse_studies(self.studies)
        if not Path(self.dataset).is_dir():
            raise FileNotFoundError(f"--dataset: no such folder: {self.dataset}")
        if self.recipe not in RECIPES:
            raise ValueError(f"--recipe must be one of {', '.join(sorted(RECIPES))}, got {self.recipe!r}")
        for name in ("seeds", "iterations", "jobs", "replicates", "input_size", "levels", "batch_size"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"--{name.replace('_', '-')} must be an integer >= 1, got {value!r}")
        if self.iterations is not None and self.minutes is not None:
            raise ValueError("give --iterations or --minutes, not both")
        if self.minutes is not None and not (isinstance(self.minutes, (int, float)) and math.isfinite(self.minutes)
                                             and self.minutes > 0):
            raise ValueError(f"--minutes must be a number > 0, got {self.minutes!r}")
        parse_threads(self.threads)
        for name in ("train_split", "split") + (("val_split",) if self.val_split else ()):
            check_plain_name(getattr(self, name), "--" + name.replace("_", "-"))
        root = Path(self.dataset)
        for name in ("train_split", "split"):
            if not (root / getattr(self, name)).is_dir():
                raise FileNotFoundError(f"--{name.replace('_', '-')}: {root / getattr(self, name)} does not exist")
        if self.val_split and not (root / self.val_split).is_dir():
            raise FileNotFoundError(f"--val-split: {root / self.val_split} does not exist (--val-split none: "
                                    f"train without validation)")
        if self.detections is not None and not Path(self.detections).is_file():
            raise FileNotFoundError(f"--detections: no such file: {self.detections}")
        if self.checkpoints:
            if self.studies != ("strategy",):
                raise ValueError("--checkpoints: only --study strategy runs on given networks (the codec and "
                                 "weighting studies train their arms)")
            for path in self.checkpoints:
                if not Path(path).is_file():
                    raise FileNotFoundError(f"--checkpoints: no such checkpoint file: {path}")
            self.checkpoints = tuple(str(p) for p in self.checkpoints)
            self.seeds, self.first_seed = len(self.checkpoints), 0


# ---------------------------------------------------------------------------------------------------- layout


def network_dir(out: str | Path, net: str, seed: int) -> Path:
    return Path(out) / "networks" / net / f"seed{seed}"


def prediction_dir(out: str | Path, net: str, variant: str, seed: int) -> Path:
    return Path(out) / "predictions" / net / variant / f"seed{seed}"


def seed_list(cfg: AblationConfig) -> list[int]:
    return list(range(cfg.first_seed, cfg.first_seed + cfg.seeds))


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text()) if path.is_file() else None
    except (OSError, ValueError):
        return None


def _canonical(value: Any) -> Any:
    """A JSON round trip (tuples become lists), so a key compares equal to the one read back from disk."""
    return json.loads(json.dumps(value, sort_keys=True, default=str))


# ---------------------------------------------------------------------------------------------------- settings


def base_settings(cfg: AblationConfig, iterations: int | None) -> dict[str, Any]:
    """The TrainConfig leaf settings every network shares: the recipe, the scale overrides, the data."""
    from hccepose.config import recipe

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
    from hccepose.config import TrainConfig

    return TrainConfig.from_dict({**base, **NETWORKS[net].changes(), "seed": seed, "out": str(run_dir),
                                  "device": device}, source="ablate")


def train_key(tcfg) -> dict:  # noqa: ANN001
    """What makes a trained network: its settings without where it is written, the device and the progress bar."""
    data = tcfg.to_dict()
    for name in ("out", "device", "progress"):
        data["run"].pop(name, None)
    return _canonical(data)


def prediction_key(cfg: AblationConfig, tkey: dict, variant: str) -> dict:
    return _canonical({"train": tkey, "inference": INFERENCES[variant].settings(), "split": cfg.split,
                       "boxes": str(Path(cfg.detections).resolve()) if cfg.detections else "gt", "vsd": cfg.vsd})


# ---------------------------------------------------------------------------------------------------- one unit


def _memo_estimator_class():  # noqa: ANN202
    from hccepose.inference.estimator import Estimator

    class MemoEstimator(Estimator):
        """An Estimator that keeps each batch's network outputs (up to :data:`MEMO_BYTES`): the inference
        variants of one network differ only after the network, so it runs once per image."""

        def probabilities(self, net, crops, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN201
            memo = self.__dict__.setdefault("_memo", {})
            digest = hashlib.sha1(np.ascontiguousarray(crops).tobytes())
            for extra in (*args, *kwargs.values()):  # e.g. a shared network's per-crop object indices
                digest.update(b"-" if extra is None else np.ascontiguousarray(extra).tobytes())
            key = (net.obj_id, crops.shape, digest.hexdigest())
            if key in memo:
                return tuple(a.copy() for a in memo[key])
            out = super().probabilities(net, crops, *args, **kwargs)
            size = sum(a.nbytes for a in out)
            if self.__dict__.get("_memo_bytes", 0) + size <= MEMO_BYTES:
                memo[key] = tuple(a.copy() for a in out)
                self.__dict__["_memo_bytes"] = self.__dict__.get("_memo_bytes", 0) + size
            return out

    return MemoEstimator


def _train_stage(tcfg, run_dir: Path, key: dict) -> dict:  # noqa: ANN001
    """Train (or continue, or reuse) one network; returns what happened."""
    from hccepose.train.loop import train

    if _read_json(run_dir / DONE_FILE) == key and (run_dir / LAST_CHECKPOINT).is_file():
        return {"cached": True}
    resume = _read_json(run_dir / STARTED_FILE) == key and (run_dir / LAST_CHECKPOINT).is_file()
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
    from hccepose.bop import BopDataset, read_results_csv
    from hccepose.evaluate.api import write_scores
    from hccepose.evaluate.runner import compute_target_errors, default_targets, pose_scores
    from hccepose.inference.estimator import inference_settings
    from hccepose.inference.predict import predict_split

    remove_owned(pred_dir, "ablate: a prediction folder")
    mark_owned(pred_dir, MADE_BY, what="prediction")
    estimator.settings = inference_settings(None, **INFERENCES[variant].settings())
    t0 = time.perf_counter()
    boxes = {"detections": cfg.detections} if cfg.detections else {"gt_boxes": True}
    pred = predict_split(cfg.dataset, cfg.split, [checkpoint], pred_dir / "predictions", estimator=estimator,
                         save_coords=False, progress=cfg.progress, threads=cfg.threads, device=device, **boxes)
    t1 = time.perf_counter()
    dataset = BopDataset(cfg.dataset)
    errors = compute_target_errors(dataset, cfg.split, read_results_csv(pred.results_csv),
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
        pkey = prediction_key(cfg, tkey, variant)
        if _read_json(pred_dir / DONE_FILE) == pkey and (pred_dir / "instances.json").is_file():
            done[variant] = {"cached": True}
            continue
        if estimator is None:
            estimator = _memo_estimator_class().from_checkpoints([checkpoint], device=device)
        done[variant] = _predict_stage(cfg, estimator, checkpoint, pred_dir, variant, device)
        atomic_write_json(pred_dir / DONE_FILE, pkey)
    return {"network": net, "seed": seed, "device": device, "training": trained, "predictions": done,
            "seconds": round(time.perf_counter() - t0, 1), "status": "done"}


# ---------------------------------------------------------------------------------------------------- the run


def resolve_device(device: str) -> str:
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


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
        raise RunError(f"--minutes: the timing probe logged no step times ({sorted(times)})")
    return (times[PROBE_STEPS] - times[PROBE_SKIP]) / (PROBE_STEPS - PROBE_SKIP)


def make_plan(cfg: AblationConfig, devices: list[str]) -> dict:
    """plan.json's content: the settings with the steps per network fixed (an earlier plan's steps are kept
    when ``--minutes`` and the other settings are the same)."""
    out = Path(cfg.out)
    settings = {k: v for k, v in asdict(cfg).items()
                if k not in ("resume", "fresh", "progress", "jobs", "out", "report_only")}
    settings = _canonical(settings)
    work = units(cfg.studies)
    n_trainings = len(work) * cfg.seeds
    earlier = _read_json(out / PLAN_FILE)
    if cfg.checkpoints:
        iterations, probe = None, None
    elif cfg.minutes is not None and earlier and earlier.get("settings") == settings:
        iterations, probe = earlier["iterations"], earlier.get("probe")
    elif cfg.minutes is not None:
        seconds = _probe_seconds_per_step(cfg, base_settings(cfg, None), resolve_device(devices[0]))
        parallel = len(devices)
        iterations = max(1, int(cfg.minutes * 60.0 * parallel / (n_trainings * seconds)))
        probe = {"seconds_per_step": round(seconds, 4), "parallel": parallel, "trainings": n_trainings}
        log.info("--minutes %g: %.3f s per step, %d trainings on %d workers -> %d steps each", cfg.minutes, seconds,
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
            if (run_dir / LAST_CHECKPOINT).is_file() and _read_json(run_dir / DONE_FILE) != key \
                    and _read_json(run_dir / STARTED_FILE) == key:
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
    from hccepose.core.devices import check_device

    cfg.check()
    out = Path(cfg.out)
    if cfg.report_only:
        plan = _read_json(out / PLAN_FILE)
        if plan is None:
            raise FileNotFoundError(f"--report-only: {out / PLAN_FILE} not found (no ablation was started there)")
        return _write_summary(cfg, plan, out, {})
    check_device(None if cfg.device == "auto" else cfg.device)
    if cfg.fresh:
        remove_owned(out, "ablate --fresh")
    ensure_owned_or_new(out, MADE_BY, "ablate --out")
    mark_owned(out, MADE_BY)
    devices = worker_devices(cfg)
    plan = make_plan(cfg, devices)
    base = plan["base"]
    stopped = interrupted_trainings(cfg, base)
    if stopped and not cfg.resume:
        raise ValueError(f"--out {out}: {len(stopped)} training run(s) stopped before they finished "
                         f"({', '.join(stopped[:4])}{', ...' if len(stopped) > 4 else ''}); give --resume to "
                         f"continue them, or --fresh to start over")
    atomic_write_json(out / PLAN_FILE, plan)
    work = [(net, seed, variants) for seed in seed_list(cfg) for net, variants in plan["variants"].items()]
    t0 = time.monotonic()
    results: list[dict] = []
    if len(devices) == 1:
        for net, seed, variants in work:
            what = "the given network" if cfg.checkpoints else "train"
            print(f"[ablate] {net} seed {seed}: {what}, then predict {', '.join(variants)}", flush=True)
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
                print(f"[ablate] {net} seed {seed} on {device}", flush=True)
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

