"""Every object of a dataset in one command: one network per object, each in ``OUT/obj_XXXXXX`` (a run folder
as :func:`hccepose.train.loop.train` writes it), one after the other in this process on a CPU or one GPU, or
one process per GPU (each taking the next object) when several devices are given. Per object a
``result.json`` records how its run ended; ``OUT/summary.json`` gathers them and is rewritten after every
object. With ``resume``, an object whose result says completed (or time budget reached) is skipped and one
with a ``last.pt`` but no such result continues from it."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import queue
import subprocess
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from hccepose.config import save_config
from hccepose.core.errors import ConfigError
from hccepose.core.io import atomic_write_json
from hccepose.model.checkpoint_files import LAST_CHECKPOINT
from hccepose.train import worker
from hccepose.train.config import TrainConfig
from hccepose.train.worker import FINISHED

log = logging.getLogger(__name__)

SUMMARY_FILE = "summary.json"
RESULT_FILE = "result.json"


def object_dir(out: str | Path, obj_id: int) -> Path:
    """The run folder of one object inside a multi-object output folder."""
    return Path(out) / f"obj_{int(obj_id):06d}"


def parse_obj_ids(spec: str, available: Sequence[int], field: str = "obj_ids") -> list[int]:
    """``all`` -> every id of ``available``; ``1,5,8`` -> those (sorted, each once). ConfigError naming
    ``field`` for a malformed list or an id that is not available."""
    spec = spec.strip()
    if spec.lower() == "all":
        if not available:
            raise ConfigError("all: the dataset has no objects", field=field)
        return sorted(int(i) for i in available)
    try:
        ids = sorted({int(part) for part in spec.split(",") if part.strip()})
    except ValueError:
        raise ConfigError(f"expected 'all' or a comma-separated list of object ids such as 1,5,8, got {spec!r}",
                          field=field) from None
    if not ids:
        raise ConfigError(f"no object ids in {spec!r}", field=field)
    missing = [i for i in ids if i not in set(available)]
    if missing:
        raise ConfigError(f"object(s) {missing} are not in the dataset's models_info.json (it has "
                          f"{sorted(available)})", field=field)
    return ids


def object_config(cfg: TrainConfig, obj_id: int, out: str | Path) -> TrainConfig:
    """``cfg`` for one object: its id, and its run folder inside ``out``."""
    return dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, obj_id=int(obj_id)),
                               run=dataclasses.replace(cfg.run, out=str(object_dir(out, obj_id))))


def read_result(run_dir: Path) -> dict | None:
    """An object's ``result.json``, or None when there is none (or it is unreadable: the run is redone)."""
    path = Path(run_dir) / RESULT_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        log.warning("%s: unreadable (%s); the object is trained again", path, e)
        return None


def default_devices(device: str) -> list[str]:
    """One entry per worker: every visible GPU when ``device`` is auto or cuda and several are visible, else
    the one device (sequential, in this process)."""
    import torch

    if device in ("auto", "cuda") and torch.cuda.is_available() and torch.cuda.device_count() > 1:
        return [f"cuda:{i}" for i in range(torch.cuda.device_count())]
    return [device]


def train_objects(cfg: TrainConfig, obj_ids: Sequence[int], out: str | Path, *, resume: bool = False,
                  devices: Sequence[str] | None = None) -> dict:
    """Train one network per object of ``obj_ids`` with the settings of ``cfg`` (its obj_id and out are
    replaced) into ``out``; returns the summary (also written to ``out/summary.json``). ``devices``: one worker
    per entry (default :func:`default_devices`); with one, the objects run here one after the other, with
    several each worker runs ``hccepose train`` in a subprocess on its device. A failing object is logged and
    recorded (status "failed") and the others go on. Without ``resume``, ``out`` must not hold object runs."""
    out = Path(out)
    existing = sorted(p.name for p in out.glob("obj_*") if p.is_dir()) if out.is_dir() else []
    if existing and not resume:
        raise ConfigError(f"{out}: already holds object runs ({', '.join(existing[:5])}"
                          f"{', ...' if len(existing) > 5 else ''}); resume to continue them, or train into another "
                          f"folder", field="out")
    out.mkdir(parents=True, exist_ok=True)
    devices = list(devices) if devices else default_devices(cfg.run.device)
    t0 = time.monotonic()
    results: dict[int, dict] = {}
    todo: list[int] = []
    for obj_id in obj_ids:
        done = read_result(object_dir(out, obj_id)) if resume else None
        if done is not None and done.get("status") in FINISHED:
            log.info("object %d: already %s (%s), skipped", obj_id, done["status"], object_dir(out, obj_id))
            results[obj_id] = {**done, "skipped": True}
        else:
            todo.append(obj_id)
    lock = threading.Lock()

    def record(obj_id: int, result: dict) -> None:
        with lock:
            atomic_write_json(object_dir(out, obj_id) / RESULT_FILE, result)
            results[obj_id] = {**result, "skipped": False}
            _write_summary(out, cfg, obj_ids, results, devices, time.monotonic() - t0)

    _write_summary(out, cfg, obj_ids, results, devices, 0.0)
    if len(devices) == 1:
        for obj_id in todo:
            record(obj_id, _train_here(object_config(cfg, obj_id, out), devices[0]))
    else:
        jobs: queue.Queue[int] = queue.Queue()
        for obj_id in todo:
            jobs.put(obj_id)

        def worker(device: str) -> None:
            while True:
                try:
                    obj_id = jobs.get_nowait()
                except queue.Empty:
                    return
                record(obj_id, _train_subprocess(object_config(cfg, obj_id, out), device))

        threads = [threading.Thread(target=worker, args=(d,), name=f"train-{d}") for d in devices]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    return _write_summary(out, cfg, obj_ids, results, devices, time.monotonic() - t0)


def _resume_flag(cfg: TrainConfig) -> bool:
    return (Path(cfg.run.out) / LAST_CHECKPOINT).is_file()


def _train_here(cfg: TrainConfig, device: str) -> dict:
    """One object in this process; an error becomes a "failed" result (logged), so the batch goes on."""
    from hccepose.train.loop import train

    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, device=device))
    resume = _resume_flag(cfg)
    log.info("object %d: %s in %s", cfg.data.obj_id, "resuming" if resume else "training", cfg.run.out)
    t0 = time.monotonic()
    try:
        r = train(cfg, resume=resume)
    except (ValueError, OSError, RuntimeError) as e:
        log.error("object %d: training failed: %s", cfg.data.obj_id, e)
        return _failed(cfg, device, str(e), time.monotonic() - t0)
    return {"obj_id": cfg.data.obj_id, "status": r.status, "steps": r.steps, "final_loss": r.final_loss,
            "best_score": r.best_score, "run_dir": str(r.run_dir), "last": str(r.last_checkpoint),
            "best": str(r.best_checkpoint) if r.best_checkpoint else None, "seconds": round(r.seconds, 1),
            "resumed": resume, "device": device}


def _train_subprocess(cfg: TrainConfig, device: str) -> dict:
    """One object in a worker subprocess (:mod:`hccepose.train.worker`) on ``device`` (a GPU is made the child's
    only visible one); its summary line is the result. A non-zero exit without one becomes a "failed" result."""
    run_dir = Path(cfg.run.out)
    run_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    child_device = device
    if device.startswith("cuda:"):
        env["CUDA_VISIBLE_DEVICES"] = device.split(":", 1)[1]
        child_device = "cuda"
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, device=child_device))
    request = save_config(cfg, run_dir / "request.yaml")
    resume = _resume_flag(cfg)
    command = worker.command(str(request), resume)
    log.info("object %d: %s on %s: %s", cfg.data.obj_id, "resuming" if resume else "training", device,
             " ".join(command))
    t0 = time.monotonic()
    with open(run_dir / "train.log", "ab") as stderr:
        proc = subprocess.run(command, env=env, stdout=subprocess.PIPE, stderr=stderr, check=False)
    lines = [line for line in proc.stdout.decode(errors="replace").splitlines() if line.startswith("{")]
    try:
        summary = json.loads(lines[-1])
    except (IndexError, ValueError):
        return _failed(cfg, device, f"the training worker exited with {proc.returncode} without a summary; see "
                                    f"{run_dir / 'train.log'}", time.monotonic() - t0)
    return {"obj_id": cfg.data.obj_id, "status": summary["status"], "steps": summary["steps"],
            "final_loss": summary["final_loss"], "best_score": summary["best_score"], "run_dir": str(run_dir),
            "last": summary["last"], "best": summary["best"], "seconds": summary["seconds"], "resumed": resume,
            "device": device}


def _failed(cfg: TrainConfig, device: str, error: str, seconds: float) -> dict:
    return {"obj_id": cfg.data.obj_id, "status": "failed", "error": error, "run_dir": str(cfg.run.out),
            "seconds": round(seconds, 1), "device": device}


def _write_summary(out: Path, cfg: TrainConfig, obj_ids: Sequence[int], results: dict[int, dict],
                   devices: Sequence[str], seconds: float) -> dict:
    counts: dict[str, int] = {}
    for r in results.values():
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    pending = [i for i in obj_ids if i not in results]
    if pending:
        counts["pending"] = len(pending)
    summary = {"dataset": cfg.data.dataset, "split": cfg.data.split, "obj_ids": [int(i) for i in obj_ids],
               "devices": list(devices), "seconds": round(seconds, 1), "counts": counts,
               "finished": all(results.get(i, {}).get("status") in FINISHED for i in obj_ids),
               "objects": [results[i] for i in obj_ids if i in results]}
    atomic_write_json(out / SUMMARY_FILE, summary)
    return summary


__all__ = ["FINISHED", "RESULT_FILE", "SUMMARY_FILE", "default_devices", "object_config", "object_dir",
           "parse_obj_ids", "read_result", "train_objects"]
