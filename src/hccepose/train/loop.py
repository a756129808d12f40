"""Training one HccePose(BF) network for one object: ``train(cfg) -> TrainResult`` and its step loop.

``train`` runs on a CPU or a GPU (AMP: float16 on CUDA, bfloat16 on a CPU with AMX or AVX512-BF16,
:mod:`.precision`) and, started under ``torchrun``, as one process of a DistributedDataParallel job (NCCL on
GPUs, gloo on CPUs, :mod:`.distributed`). ``cfg.optim.batch_size`` is per process.

- Data order: :class:`hccepose.data.StepSampler` (step k of rank r takes fixed stream positions), samples
  seeded by ``(seed, epoch, index)``; a resumed run therefore sees exactly the batches an uninterrupted run
  would have seen.
- Checkpoints (``RUN_DIR/last.pt`` every ``checkpoint_interval`` steps and at the end, ``best.pt`` on the best
  validation score) are :class:`hccepose.model.checkpoint.Checkpoint` records written atomically; they hold
  what inference needs and the optimiser, AMP scaler, loss histogram buffers, step and RNG states.
- ``resume=True`` continues from ``RUN_DIR/last.pt``; on a CPU with a fixed seed the result is bit-for-bit
  that of an uninterrupted run.
- Validation every ``val_interval`` steps on a held-out split or held-out scenes (:mod:`.validation`); the
  score (ADD(-S) recall, else mean 5 % coordinate accuracy; ties go to the 5 % coordinate accuracy, then the
  loss) picks ``best.pt``.
- Logs (:mod:`.logs`): a tqdm bar (ETA, loss), ``metrics.jsonl`` and TensorBoard event files under ``RUN_DIR/tb``.
- A NaN/inf loss skips the step (no update; BatchNorm statistics and the loss histogram restored) with a
  warning; ``max_bad_steps`` in a row stop the run (status ``"diverged"``, last.pt still written from the last
  good state).
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import DataLoader

from hccepose.data import CropDataset, StepSampler, worker_init
from hccepose.model.checkpoint import Checkpoint, ResumeState, save_checkpoint
from hccepose.train.config import TrainConfig
from hccepose.train.distributed import all_true, barrier, close_distributed, gather_rng_states, init_distributed
from hccepose.train.logs import LossWindow, MetricsLogger, ProgressBar
from hccepose.train.precision import autocast_context
from hccepose.train.run import Run, resume_from, setup_run
from hccepose.train.schedule import lr_factor, over_budget, progress
from hccepose.train.setup import crop_settings
from hccepose.train.stop import StopRequest, stop_on_signals
from hccepose.train.validation import evaluate_crops, select_decode_levels

log = logging.getLogger(__name__)

#: without a progress bar (``--no-progress``), a progress line at most this often
PROGRESS_LOG_SECONDS = 30.0


@dataclass
class TrainResult:
    """What a run did: where it wrote, how far it got and why it stopped."""

    run_dir: Path
    steps: int
    status: str  # "completed" | "time_budget" | "diverged" | "stopped" (a signal: stop_signal)
    last_checkpoint: Path | None
    best_checkpoint: Path | None
    best_score: float | None
    final_loss: float | None
    seconds: float
    history: list[dict] = field(default_factory=list)  # train log records
    val_history: list[dict] = field(default_factory=list)
    skipped_steps: int = 0
    model: nn.Module | None = None  # the trained network (unwrapped, on the training device)
    stop_signal: str | None = None  # the signal a "stopped" run stopped on

    def summary(self) -> dict:
        """The run's one-line JSON summary (what ``hccepose train`` prints, and a worker process reports)."""
        return {"run_dir": str(self.run_dir), "status": self.status, "steps": self.steps,
                "final_loss": self.final_loss, "best_score": self.best_score, "last": str(self.last_checkpoint),
                "best": str(self.best_checkpoint) if self.best_checkpoint else None, "seconds": round(self.seconds, 1),
                "skipped_steps": self.skipped_steps, **({"signal": self.stop_signal} if self.stop_signal else {})}


def train(cfg: TrainConfig, *, resume: bool = False, inject_nan_at: Iterable[int] = ()) -> TrainResult:
    """Train one network as ``cfg`` says (see the module docstring); returns a :class:`TrainResult`.

    ``resume``: continue from ``cfg.run.out/last.pt`` (a fresh run when it does not exist).
    ``inject_nan_at``: steps whose loss is replaced by NaN (for testing the NaN guard).
    """
    t_start = time.monotonic()
    ctx = init_distributed(cfg.run.device)
    try:
        run = setup_run(cfg, ctx, t_start)
        resume_from(run, resume)
        return _train(run, set(int(s) for s in inject_nan_at))
    finally:
        close_distributed(ctx)


def save_run_checkpoint(run: Run, path: Path, gather: bool = True, decode_levels: int | None = None) -> Path:
    """Write the run's state as a checkpoint at ``path`` (main rank). ``gather`` (collective: every rank must
    call) stores every rank's RNG state, so that a resumed DDP run continues each rank's stream."""
    rng = gather_rng_states(run.ctx, gather)
    ckpt = Checkpoint(
        network=run.net_cfg, obj_id=run.cfg.data.obj_id, info=run.info, weights=run.model.state_dict(),
        crop_scale=run.cfg.data.crop_scale, decode_levels=decode_levels, config=run.cfg.to_dict(), step=run.step,
        best_score=run.best_score, best_key=run.best_key, val=run.last_val,
        resume=ResumeState(optimizer=run.optimizer.state_dict(), scaler=run.scaler.state_dict(),
                           loss=run.loss_fn.state_dict(), rng=rng, nan_streak=run.nan_streak,
                           world_size=run.ctx.world))
    if run.ctx.main:
        save_checkpoint(ckpt, path)
    return path


def _make_loader(run: Run) -> DataLoader:
    cfg, ctx = run.cfg, run.ctx
    batch, workers = cfg.optim.batch_size, cfg.data.workers
    sampler = StepSampler(len(run.train_ds), batch, seed=cfg.run.seed, rank=ctx.rank, world_size=ctx.world,
                          start_step=run.step, total_steps=cfg.optim.iterations)
    return DataLoader(run.train_ds, batch_size=batch, sampler=sampler, num_workers=workers,
                      worker_init_fn=worker_init if workers > 0 else None, pin_memory=run.device.type == "cuda",
                      persistent_workers=False, prefetch_factor=4 if workers > 0 else None)


def _batch_to(batch: dict, device: torch.device) -> dict:
    return {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def _set_learning_rate(run: Run) -> None:
    optim = run.cfg.optim
    if optim.lr_schedule != "constant" or optim.warmup > 0:
        factor = lr_factor(optim, run.step, progress(run.step, run.elapsed(), optim, run.ctx, run.device))
        for group in run.optimizer.param_groups:
            group["lr"] = optim.lr * factor


def train_step(run: Run, batch: dict, nan_steps: set[int]) -> dict[str, float]:
    """One optimiser step on ``batch`` (skipped, with its BatchNorm / loss-buffer changes undone, when the loss
    is not finite on some rank); returns the loss statistics. Sets ``run.status = "diverged"`` after
    ``max_bad_steps`` non-finite steps in a row."""
    cfg = run.cfg
    # BatchNorm running stats and the loss histogram change in forward: keep them to undo a skipped step
    saved = [b.detach().clone() for b in run.state_buffers]
    objects = (batch["object_index"],) if "object_index" in batch else ()  # a shared network's crops (train.shared)
    with autocast_context(run.device, run.use_amp):
        out = run.ddp(batch["image"].contiguous(memory_format=run.memory_format), *objects)
    loss, stats = run.loss_fn(out.float(), batch["mask"], batch["front_codes"], batch["back_codes"], *objects)
    if run.step in nan_steps:
        loss = loss * float("nan")
    finite = all_true(bool(torch.isfinite(loss.detach()).item()), run.ctx, run.device)
    run.optimizer.zero_grad(set_to_none=True)
    if finite:
        run.scaler.scale(loss).backward()
        run.scaler.step(run.optimizer)
        run.scaler.update()
        run.nan_streak = 0
        run.final_loss = stats["loss"]
        run.window.add(stats)
    else:
        with torch.no_grad():
            for b, kept in zip(run.state_buffers, saved):
                b.copy_(kept)
        run.nan_streak += 1
        run.skipped += 1
        warnings.warn(f"step {run.step}: non-finite loss ({stats['loss']}), step skipped "
                      f"({run.nan_streak} in a row, limit {cfg.optim.max_bad_steps})", RuntimeWarning, stacklevel=1)
        if run.nan_streak >= cfg.optim.max_bad_steps:
            run.status = "diverged"
    run.step += 1
    return stats


def _log_train(run: Run, stats: dict[str, float], logger: MetricsLogger) -> None:
    """The train log line: learning rate, throughput, skipped steps, the window's mean losses (and the hcce/hbce
    level weights of the last step)."""
    now = time.monotonic()
    w = run.window
    rec = {"kind": "train", "step": run.step, "lr": run.optimizer.param_groups[0]["lr"],
           "samples_per_s": w.steps * run.cfg.optim.batch_size * run.ctx.world / max(now - w.started, 1e-9),
           "elapsed_s": now - run.t_start, "skipped": run.skipped, "threads": run.threads.threads}
    rec.update(w.means())
    if run.net_cfg.scheme != "cce":
        rec.update({k: v for k, v in stats.items() if k.startswith("w/front/x/")})
    run.history.append(rec)
    logger.write(rec)
    w.reset(now)


def validate(run: Run, logger: MetricsLogger) -> None:
    """Validate on the main rank, log it, and write ``best.pt`` (with its decode levels) on a new best key
    (score, then 5 % coordinate accuracy, then -loss); every rank waits for it."""
    if run.ctx.main:
        cfg = run.cfg
        run.last_val = evaluate_crops(run.model, run.val_ds, run.loss_fn, run.device, batch_size=cfg.optim.batch_size,
                                      pnp=cfg.validation.val_pnp, seed=cfg.run.seed, amp=run.use_amp)
        rec = {"kind": "val", "step": run.step, **run.last_val}
        run.val_history.append(rec)
        logger.write(rec)
        key = [float(run.last_val["score"]), float(run.last_val["coord_5"]), -float(run.last_val.get("loss", 0.0))]
        if run.best_key is None or key > run.best_key:
            run.best_key, run.best_score = key, key[0]
            levels, _ = select_decode_levels(run.model, run.val_ds, run.device, cfg.optim.batch_size)
            save_run_checkpoint(run, run.best_path, gather=False, decode_levels=levels)
    barrier(run.ctx)


def _after_step(run: Run, stats: dict[str, float], logger: MetricsLogger, bar: ProgressBar, start_step: int,
                validate_fn: Callable[..., None] = validate,
                save_fn: Callable[..., Path] = save_run_checkpoint) -> None:
    """Progress bar, train log line, validation and the periodic last.pt after step ``run.step`` (``validate_fn``
    / ``save_fn``: how the run validates and checkpoints; a shared network's differ, :mod:`.shared`)."""
    cfg, step = run.cfg, run.step
    bar.update(run.final_loss)
    if step % cfg.run.log_interval == 0 or step == cfg.optim.iterations:
        _log_train(run, stats, logger)
    if run.val_ds is not None and (step % cfg.validation.val_interval == 0 or step == cfg.optim.iterations):
        validate_fn(run, logger)
    if step % cfg.run.checkpoint_interval == 0 and step < cfg.optim.iterations:
        save_fn(run, run.last_path)


def _steps(run: Run, loader: DataLoader, nan_steps: set[int], logger: MetricsLogger,
           validate_fn: Callable[..., None] = validate, save_fn: Callable[..., Path] = save_run_checkpoint,
           label: str | None = None) -> None:
    """The step loop: until ``iterations``, the time budget, or divergence (``label``: the progress bar's)."""
    cfg = run.cfg
    main, bar_on = run.ctx.main, cfg.run.progress
    bar = ProgressBar(main and bar_on, cfg.optim.iterations, run.step, label or f"train obj {cfg.data.obj_id}",
                      log_seconds=PROGRESS_LOG_SECONDS if main and not bar_on else None,
                      budget_minutes=cfg.optim.minutes)
    it: Iterator[dict] = iter(loader)
    start_step = run.step
    try:
        with stop_on_signals() as stop:
            _loop(run, it, nan_steps, logger, bar, start_step, validate_fn, save_fn, stop)
    finally:
        bar.close()
        del it


def _loop(run: Run, it: Iterator[dict], nan_steps: set[int], logger: MetricsLogger, bar: ProgressBar,
          start_step: int, validate_fn: Callable[..., None], save_fn: Callable[..., Path], stop: StopRequest) -> None:
    """Steps until ``iterations``, the time budget, divergence or a stop signal (every rank stops together)."""
    cfg = run.cfg
    while run.step < cfg.optim.iterations:
        in_budget = not over_budget(run.elapsed(), cfg.optim)
        if cfg.optim.minutes is not None or run.ctx.enabled:
            go = all_true(in_budget and stop.signal is None, run.ctx, run.device)
        else:
            go = stop.signal is None
        if not go:
            if stop.signal is not None or in_budget:
                run.status, run.stop_signal = "stopped", stop.signal or "peer"
            else:
                run.status = "time_budget"
            break
        _set_learning_rate(run)
        stats = train_step(run, _batch_to(next(it), run.device), nan_steps)
        run.threads.step_done()
        if run.status == "diverged":
            break
        _after_step(run, stats, logger, bar, start_step, validate_fn, save_fn)


def _choose_decode_levels(run: Run, logger: MetricsLogger) -> int | None:
    """The final checkpoint's decode levels (main rank): on held-out crops when there are some, else on
    training crops without DZI / augmentation."""
    if not run.ctx.main:
        return None
    chooser = run.val_ds or CropDataset(run.train_ds.instances, run.mesh, run.info,
                                        crop_settings(run.cfg, run.net_cfg, False), run.cfg.run.seed)
    levels, accuracy = select_decode_levels(run.model, chooser, run.device, run.cfg.optim.batch_size)
    logger.write({"kind": "decode_levels", "step": run.step, "decode_levels": levels,
                  "coord_5_by_levels": accuracy})
    return levels


def start_training(run: Run) -> MetricsLogger:
    """The run's metrics logger, its config.yaml written (main rank), the network and loss in training mode and
    a fresh loss window: what a per-object and a shared run do before their first step."""
    logger = MetricsLogger(run.run_dir, run.cfg.run.tensorboard, run.ctx.main)
    if run.ctx.main:
        from hccepose.config import save_config

        save_config(run.cfg, run.run_dir / "config.yaml")
    run.ddp.train()
    run.loss_fn.train()
    run.window = LossWindow()
    return logger


def _train(run: Run, nan_steps: set[int]) -> TrainResult:
    logger = start_training(run)
    _steps(run, _make_loader(run), nan_steps, logger)
    save_run_checkpoint(run, run.last_path, decode_levels=_choose_decode_levels(run, logger))
    if run.status == "stopped":
        logger.write({"kind": "stopped", "step": run.step, "signal": run.stop_signal})
    logger.write({"kind": "end", "step": run.step, "status": run.status, "seconds": run.elapsed(),
                  "skipped": run.skipped, "threads": run.threads.summary()})
    logger.close()
    if run.ctx.main:
        log.info("training %s after %d steps (%s)", run.status, run.step, run.last_path)
    best = run.best_path if run.best_path.is_file() else None
    return TrainResult(run_dir=run.run_dir, steps=run.step, status=run.status, last_checkpoint=run.last_path,
                       best_checkpoint=best, best_score=run.best_score, final_loss=run.final_loss,
                       seconds=run.elapsed(), history=run.history, val_history=run.val_history,
                       skipped_steps=run.skipped, model=run.model, stop_signal=run.stop_signal)


__all__ = ["TrainResult", "save_run_checkpoint", "train", "train_step", "validate"]
