"""One network for several objects of a dataset (``hccepose train --obj-ids all|1,2,3 --shared``):
``train_shared(cfg, obj_ids) -> TrainResult``.

The run is the per-object loop's (:mod:`.loop`: the same step, sample order, schedule, precision, DDP under
``torchrun``, NaN guard, logs and ``--resume``), with what several objects change:

- data: :class:`hccepose.data.MultiObjectCropDataset` of every object's training crops from the same split and
  scenes (the config's data settings), each object equally often;
- network: :class:`hccepose.model.shared.SharedCodeNetwork` (``conditioning``: FiLM, the default, or per-object
  output heads);
  each object keeps its own models_info box, codec decoding and symmetry-canonical labels;
- loss: :class:`hccepose.model.shared.SharedLoss`, one set of error histograms (level weights) per object;
- validation: each object's held-out crops through its :class:`~hccepose.model.shared.ObjectView`; the val record
  holds the means over the objects (each object counts once) and ``obj_ID/score``, ``obj_ID/add_s``,
  ``obj_ID/coord_5``; ``best.pt`` follows the mean (score, 5 % coordinate accuracy, -loss);
- checkpoints: :class:`hccepose.model.checkpoint.SharedCheckpoint` (``RUN/last.pt``, ``RUN/best.pt``) with the
  decode levels chosen per object.
"""

from __future__ import annotations

import dataclasses
import logging
import random
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hccepose.bop import BopDataset
from hccepose.bop.models_dir import load_models_dir
from hccepose.core.errors import ConfigError
from hccepose.core.model_info import ModelInfo
from hccepose.core.threads import ThreadGovernor
from hccepose.data import CropDataset, MultiObjectCropDataset
from hccepose.mesh import Mesh
from hccepose.model import NetworkConfig
from hccepose.model.checkpoint import ResumeState, SharedCheckpoint, load_any_checkpoint, save_checkpoint
from hccepose.model.shared import (
    DEFAULT_CONDITIONING,
    ObjectView,
    SharedCodeNetwork,
    SharedLoss,
    build_shared_network,
    check_conditioning,
)
from hccepose.train.config import TrainConfig
from hccepose.train.distributed import (
    DistContext,
    barrier,
    close_distributed,
    gather_rng_states,
    init_distributed,
    resolve_device,
)
from hccepose.train.logs import LossWindow, MetricsLogger
from hccepose.train.loop import TrainResult, _make_loader, _steps, start_training
from hccepose.train.precision import adam_optimizer, amp_enabled
from hccepose.train.run import Run, _wrap, restore_training_state, thread_governor
from hccepose.train.setup import build_datasets, crop_settings, network_config
from hccepose.train.validation import evaluate_crops, select_decode_levels

__all__ = ["SharedRun", "save_shared_checkpoint", "train_shared"]

log = logging.getLogger(__name__)

#: the per-object validation metrics the val record keeps beside the means
PER_OBJECT_KEYS = ("score", "add_s", "coord_5", "loss")


@dataclass(eq=False)
class SharedRun:
    """One training process of a shared network: the fields :class:`hccepose.train.run.Run` has for one object,
    with the objects' meshes, ModelInfos and validation crops per object (``val_ds``: one CropDataset per
    object, in ``obj_ids`` order, or None)."""

    cfg: TrainConfig
    ctx: DistContext
    device: torch.device
    net_cfg: NetworkConfig
    obj_ids: list[int]
    conditioning: str
    meshes: dict[int, Mesh]
    infos: dict[int, ModelInfo]
    train_ds: MultiObjectCropDataset
    val_ds: list[CropDataset] | None
    model: SharedCodeNetwork
    loss_fn: SharedLoss
    optimizer: torch.optim.Optimizer
    scaler: torch.amp.GradScaler
    use_amp: bool
    memory_format: torch.memory_format
    t_start: float
    ddp: nn.Module | None = None
    step: int = 0
    best_score: float | None = None
    best_key: list[float] | None = None
    nan_streak: int = 0
    status: str = "completed"
    stop_signal: str | None = None  # as train.run.Run's
    final_loss: float | None = None
    skipped: int = 0
    last_val: dict | None = None
    history: list[dict] = field(default_factory=list)
    val_history: list[dict] = field(default_factory=list)
    window: LossWindow = field(default_factory=LossWindow)
    threads: ThreadGovernor | None = None

    run_dir = Run.run_dir
    last_path = Run.last_path
    best_path = Run.best_path
    state_buffers = Run.state_buffers
    elapsed = Run.elapsed


def train_shared(cfg: TrainConfig, obj_ids: Sequence[int], conditioning: str = DEFAULT_CONDITIONING, *,
                 resume: bool = False, inject_nan_at: Iterable[int] = ()) -> TrainResult:
    """Train one network for ``obj_ids`` (the config's ``data.obj_id`` is ignored) into ``cfg.run.out``; see the
    module docstring. ``resume``: continue from ``OUT/last.pt`` (refused when it was written for other objects, a
    different network or conditioning). ``inject_nan_at``: steps whose loss is made NaN (tests)."""
    ids = [int(i) for i in obj_ids]
    if not ids or len(set(ids)) != len(ids):
        raise ConfigError(f"a shared network needs distinct object ids, got {ids}", field="obj_ids")
    check_conditioning(conditioning, len(ids))
    t_start = time.monotonic()
    ctx = init_distributed(cfg.run.device)
    try:
        run = setup_shared_run(cfg, ids, conditioning, ctx, t_start)
        resume_shared(run, resume)
        return _train(run, {int(s) for s in inject_nan_at})
    finally:
        close_distributed(ctx)


def setup_shared_run(cfg: TrainConfig, obj_ids: list[int], conditioning: str, ctx: DistContext,
                     t_start: float) -> SharedRun:
    """As :func:`hccepose.train.run.setup_run`, for every object of ``obj_ids``."""
    device = resolve_device(cfg.run.device, ctx.local_rank)
    threads = thread_governor(cfg.run.threads, device, cfg.data.workers)
    net_cfg = network_config(cfg)
    if ctx.main:
        Path(cfg.run.out).mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.run.seed + ctx.rank)
    random.seed(cfg.run.seed + ctx.rank)
    dataset = BopDataset(cfg.data.dataset)
    meshes, infos = load_models_dir(dataset.models_dir)
    missing = [i for i in obj_ids if i not in meshes or i not in infos]
    if missing:
        raise ValueError(f"{dataset.models_dir}: no model for obj_id(s) {missing} (found {sorted(meshes)})")
    train_sets, val_sets = [], []
    for obj_id in obj_ids:
        one = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, obj_id=obj_id))
        train_set, val_set = build_datasets(one, net_cfg, meshes[obj_id], infos[obj_id], dataset)
        train_sets.append(train_set)
        val_sets.append(val_set)
    torch.manual_seed(cfg.run.seed)  # the same initial weights on every rank
    memory_format = torch.channels_last if cfg.network.channels_last else torch.contiguous_format
    model = build_shared_network(net_cfg, len(obj_ids), conditioning).to(device, memory_format=memory_format)
    loss = cfg.loss
    loss_fn = SharedLoss(len(obj_ids), net_cfg.scheme, net_cfg.levels, loss.gamma, loss.sigma, loss.window,
                         loss.weighting, code_mask=loss.code_mask).to(device)
    optimizer = adam_optimizer(model.parameters(), cfg.optim.lr, device)
    use_amp = amp_enabled(cfg.run.amp, device)
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp and device.type == "cuda")
    train_ds = MultiObjectCropDataset(train_sets)
    log.info("shared network (%s) for objects %s: %d crops of each per epoch", conditioning, obj_ids,
             train_ds.longest)
    return SharedRun(cfg=cfg, ctx=ctx, device=device, net_cfg=net_cfg, obj_ids=list(obj_ids),
                     conditioning=conditioning, meshes={i: meshes[i] for i in obj_ids},
                     infos={i: infos[i] for i in obj_ids}, train_ds=train_ds,
                     val_ds=val_sets if all(v is not None for v in val_sets) else None, model=model, loss_fn=loss_fn,
                     optimizer=optimizer, scaler=scaler, use_amp=use_amp, memory_format=memory_format,
                     t_start=t_start, threads=threads)


def resume_shared(run: SharedRun, resume: bool) -> None:
    """With ``resume``, load ``last.pt`` into the run (ValueError when it is a one-object checkpoint or was
    written for other objects, network or conditioning); then wrap the network in DDP."""
    if resume and run.last_path.is_file():
        ckpt = load_any_checkpoint(run.last_path)
        if not isinstance(ckpt, SharedCheckpoint):
            raise ValueError(f"{run.last_path}: a one-object checkpoint (object {ckpt.obj_id}); a shared run "
                             f"cannot resume from it (another run folder?)")
        if (ckpt.obj_ids, ckpt.network, ckpt.conditioning) != (run.obj_ids, run.net_cfg, run.conditioning):
            raise ValueError(f"{run.last_path}: written for objects {ckpt.obj_ids} / {ckpt.conditioning} / network "
                             f"{ckpt.network}, cannot resume with objects {run.obj_ids} / {run.conditioning} / "
                             f"{run.net_cfg}")
        restore_training_state(run, ckpt)  # type: ignore[arg-type]  # SharedRun has the fields it reads
    elif resume:
        log.warning("resume: %s does not exist, starting a fresh run", run.last_path)
    run.ddp = _wrap(run)  # type: ignore[arg-type]  # SharedRun has the fields _wrap reads


def save_shared_checkpoint(run: SharedRun, path: Path, gather: bool = True,
                           decode_levels: dict[int, int | None] | None = None) -> Path:
    """Write the run's state as a SharedCheckpoint at ``path`` (main rank; ``gather`` is collective, as in
    :func:`hccepose.train.loop.save_run_checkpoint`)."""
    rng = gather_rng_states(run.ctx, gather)
    ckpt = SharedCheckpoint(
        network=run.net_cfg, obj_ids=run.obj_ids, infos=run.infos, weights=run.model.state_dict(),
        conditioning=run.conditioning, crop_scale=run.cfg.data.crop_scale, decode_levels=dict(decode_levels or {}),
        config=run.cfg.to_dict(), step=run.step, best_score=run.best_score, best_key=run.best_key, val=run.last_val,
        resume=ResumeState(optimizer=run.optimizer.state_dict(), scaler=run.scaler.state_dict(),
                           loss=run.loss_fn.state_dict(), rng=rng, nan_streak=run.nan_streak,
                           world_size=run.ctx.world))
    if run.ctx.main:
        save_checkpoint(ckpt, path)
    return path


def validate_objects(run: SharedRun) -> dict[str, float]:
    """Each object's validation metrics (:func:`hccepose.train.validation.evaluate_crops` through its
    ObjectView): their means over the objects, and ``obj_ID/KEY`` for :data:`PER_OBJECT_KEYS`."""
    cfg = run.cfg
    assert run.val_ds is not None
    per = [evaluate_crops(ObjectView(run.model, k), ds, run.loss_fn.losses[k], run.device,
                          batch_size=cfg.optim.batch_size, pnp=cfg.validation.val_pnp, seed=cfg.run.seed,
                          amp=run.use_amp) for k, ds in enumerate(run.val_ds)]
    keys = set.intersection(*(set(m) for m in per))
    out = {key: float(np.mean([m[key] for m in per])) for key in sorted(keys)}
    for obj_id, m in zip(run.obj_ids, per):
        out.update({f"obj_{obj_id}/{key}": float(m[key]) for key in PER_OBJECT_KEYS if key in m})
    return out


def choose_decode_levels(run: SharedRun, sets: Sequence[CropDataset]) -> tuple[dict[int, int], dict[int, list]]:
    """Per object, the decode levels :func:`hccepose.train.validation.select_decode_levels` picks on its crops
    of ``sets``; returns (levels by object id, accuracy per level count by object id)."""
    levels, accuracy = {}, {}
    for k, (obj_id, ds) in enumerate(zip(run.obj_ids, sets)):
        levels[obj_id], accuracy[obj_id] = select_decode_levels(ObjectView(run.model, k), ds, run.device,
                                                                run.cfg.optim.batch_size)
    return levels, accuracy


def validate(run: SharedRun, logger: MetricsLogger) -> None:
    """Validate every object on the main rank, log it, write ``best.pt`` on a new best mean key; all ranks wait."""
    if run.ctx.main:
        run.last_val = validate_objects(run)
        rec = {"kind": "val", "step": run.step, **run.last_val}
        run.val_history.append(rec)
        logger.write(rec)
        val = run.last_val
        key = [float(val["score"]), float(val["coord_5"]), -float(val.get("loss", 0.0))]
        if run.best_key is None or key > run.best_key:
            run.best_key, run.best_score = key, key[0]
            levels, _ = choose_decode_levels(run, run.val_ds)
            save_shared_checkpoint(run, run.best_path, gather=False, decode_levels=levels)
    barrier(run.ctx)


def _final_decode_levels(run: SharedRun, logger: MetricsLogger) -> dict[int, int] | None:
    """The final checkpoint's decode levels per object (main rank): on the validation crops, else on training
    crops without DZI / augmentation."""
    if not run.ctx.main:
        return None
    sets = run.val_ds or [CropDataset(d.instances, d.mesh, d.info, crop_settings(run.cfg, run.net_cfg, False),
                                      run.cfg.run.seed) for d in run.train_ds.datasets]
    levels, accuracy = choose_decode_levels(run, sets)
    logger.write({"kind": "decode_levels", "step": run.step, "decode_levels": {str(k): v for k, v in levels.items()},
                  "coord_5_by_levels": {str(k): v for k, v in accuracy.items()}})
    return levels


def _train(run: SharedRun, nan_steps: set[int]) -> TrainResult:
    logger = start_training(run)  # type: ignore[arg-type]
    _steps(run, _make_loader(run), nan_steps, logger, validate_fn=validate,  # type: ignore[arg-type]
           save_fn=save_shared_checkpoint, label=f"train shared {','.join(map(str, run.obj_ids))}")
    save_shared_checkpoint(run, run.last_path, decode_levels=_final_decode_levels(run, logger))
    if run.status == "stopped":
        logger.write({"kind": "stopped", "step": run.step, "signal": run.stop_signal})
    logger.write({"kind": "end", "step": run.step, "status": run.status, "seconds": run.elapsed(),
                  "skipped": run.skipped, "threads": run.threads.summary(), "obj_ids": run.obj_ids,
                  "conditioning": run.conditioning})
    logger.close()
    if run.ctx.main:
        log.info("shared training %s after %d steps (%s)", run.status, run.step, run.last_path)
    best = run.best_path if run.best_path.is_file() else None
    return TrainResult(run_dir=run.run_dir, steps=run.step, status=run.status, last_checkpoint=run.last_path,
                       best_checkpoint=best, best_score=run.best_score, final_loss=run.final_loss,
                       seconds=run.elapsed(), history=run.history, val_history=run.val_history,
                       skipped_steps=run.skipped, model=run.model, stop_signal=run.stop_signal)
