"""The state one training process holds between steps (:class:`Run`), how it is built from a TrainConfig
(:func:`setup_run`) and how a checkpoint puts it back (:func:`resume_from`)."""

from __future__ import annotations

import functools
import json
import logging
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from hccepose.bop import BopDataset
from hccepose.config import ConfigError, leaves
from hccepose.core.model_info import ModelInfo
from hccepose.core.threads import ThreadGovernor, parse_threads
from hccepose.data import CropDataset
from hccepose.mesh import Mesh
from hccepose.model import HierarchicalLoss, NetworkConfig, build_network
from hccepose.model.checkpoint import Checkpoint, SharedCheckpoint, load_checkpoint
from hccepose.model.checkpoint_files import BEST_CHECKPOINT, LAST_CHECKPOINT
from hccepose.train.config import TrainConfig
from hccepose.train.distributed import DistContext, resolve_device, restore_rng_state
from hccepose.train.logs import LossWindow
from hccepose.train.precision import adam_optimizer, amp_enabled
from hccepose.train.setup import build_datasets, load_object, network_config

log = logging.getLogger(__name__)


@dataclass(eq=False)
class Run:
    """One training process: what it trains (config, object, crops), with what (network, its DDP wrapper, loss,
    optimiser, AMP scaler) and how far it is (step, best validation, non-finite streak, logs)."""

    cfg: TrainConfig
    ctx: DistContext
    device: torch.device
    net_cfg: NetworkConfig
    mesh: Mesh
    info: ModelInfo
    train_ds: CropDataset
    val_ds: CropDataset | None
    model: nn.Module  # unwrapped (SyncBatchNorm-converted modules keep the same state_dict keys)
    loss_fn: HierarchicalLoss
    optimizer: torch.optim.Optimizer
    scaler: torch.amp.GradScaler
    use_amp: bool
    memory_format: torch.memory_format
    t_start: float
    ddp: nn.Module | None = None  # the module the steps call (the DDP wrapper, or model itself)
    step: int = 0
    best_score: float | None = None
    best_key: list[float] | None = None
    nan_streak: int = 0
    status: str = "completed"
    stop_signal: str | None = None  # what a "stopped" run stopped on ("SIGTERM", "SIGINT"; "peer": another rank)
    final_loss: float | None = None
    skipped: int = 0
    last_val: dict | None = None
    history: list[dict] = field(default_factory=list)
    val_history: list[dict] = field(default_factory=list)
    window: LossWindow = field(default_factory=LossWindow)
    threads: ThreadGovernor | None = None  # the CPU thread count (made by setup_run)

    @property
    def run_dir(self) -> Path:
        return Path(self.cfg.run.out)

    @property
    def last_path(self) -> Path:
        return self.run_dir / LAST_CHECKPOINT

    @property
    def best_path(self) -> Path:
        return self.run_dir / BEST_CHECKPOINT

    @property
    def state_buffers(self) -> list[torch.Tensor]:
        """The buffers a forward pass changes (BatchNorm statistics, the loss histogram): what a skipped step
        restores."""
        kept = [b for b in self.model.buffers() if b.is_floating_point() or b.dtype == torch.long]
        return kept + list(self.loss_fn.buffers())

    def elapsed(self) -> float:
        """Seconds since ``train`` was called."""
        return time.monotonic() - self.t_start


def setup_run(cfg: TrainConfig, ctx: DistContext, t_start: float) -> Run:
    """Seed, load the object and its crops, build the network (the same initial weights on every rank), the
    loss, Adam and the AMP scaler. The DDP wrapper is made by :func:`resume_from` (after the weights are final)."""
    device = resolve_device(cfg.run.device, ctx.local_rank)
    threads = thread_governor(cfg.run.threads, device, cfg.data.workers)
    net_cfg = network_config(cfg)
    if ctx.main:
        Path(cfg.run.out).mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.run.seed + ctx.rank)
    random.seed(cfg.run.seed + ctx.rank)
    dataset = BopDataset(cfg.data.dataset)
    mesh, info = load_object(dataset, cfg.data.obj_id)
    train_ds, val_ds = build_datasets(cfg, net_cfg, mesh, info, dataset)
    torch.manual_seed(cfg.run.seed)  # the same initial weights on every rank
    memory_format = torch.channels_last if cfg.network.channels_last else torch.contiguous_format
    model = build_network(net_cfg).to(device, memory_format=memory_format)
    loss = cfg.loss
    loss_fn = HierarchicalLoss(net_cfg.scheme, net_cfg.levels, loss.gamma, loss.sigma, loss.window, loss.weighting,
                               code_mask=loss.code_mask)
    loss_fn.to(device)
    optimizer = adam_optimizer(model.parameters(), cfg.optim.lr, device)
    use_amp = amp_enabled(cfg.run.amp, device)
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp and device.type == "cuda")  # bfloat16 needs no scaling
    return Run(cfg=cfg, ctx=ctx, device=device, net_cfg=net_cfg, mesh=mesh, info=info, train_ds=train_ds,
               val_ds=val_ds, model=model, loss_fn=loss_fn, optimizer=optimizer, scaler=scaler, use_amp=use_amp,
               memory_format=memory_format, t_start=t_start, threads=threads)


def thread_governor(threads: str, device: torch.device, workers: int = 0) -> ThreadGovernor:
    """The ``threads`` setting: a fixed count, or (``auto``) on a CPU the governor that keeps the faster of the
    count torch starts with (all cores, or OMP_NUM_THREADS) less one per data-loading worker (each worker is a
    busy process of its own) and one thread, as the machine's load changes (:mod:`hccepose.core.threads`); on a
    GPU the count torch has. It never raises the count above torch's own, so a process that set one thread (a
    forked DDP rank, say) keeps it."""
    fixed = parse_threads(threads, "threads")
    start = torch.get_num_threads()
    if fixed is None and device.type != "cpu":
        fixed = start
    return ThreadGovernor(fixed=fixed, cores=max(1, start - workers) if device.type == "cpu" else start)


def resume_from(run: Run, resume: bool) -> None:
    """With ``resume``, load ``last.pt`` into the run (weights, optimiser, scaler, loss buffers, step, best,
    this rank's RNG); ValueError when it was written for another object or network. Then wrap the network in
    DDP (SyncBatchNorm first when asked for, CUDA only)."""
    if resume and run.last_path.is_file():
        ckpt = load_checkpoint(run.last_path)
        if ckpt.obj_id != run.cfg.data.obj_id or ckpt.network != run.net_cfg:
            raise ValueError(f"{run.last_path}: written for obj_id {ckpt.obj_id} / network {ckpt.network}, cannot "
                             f"resume with obj_id {run.cfg.data.obj_id} / {run.net_cfg}")
        restore_training_state(run, ckpt)
    elif resume:
        log.warning("resume: %s does not exist, starting a fresh run", run.last_path)
    run.ddp = _wrap(run)


#: settings a resumed run may change: how it runs, validates and how long, not what it learns (the ``run`` and
#: ``validation`` sections whole, and these leaves)
RESUME_MAY_CHANGE = ("data.dataset", "data.workers", "data.cache_images", "network.pretrained",
                     "network.channels_last", "optim.iterations", "optim.minutes", "optim.max_bad_steps")


def check_resume_settings(saved: dict, cfg: TrainConfig, path: Path) -> None:
    """ConfigError (field ``resume``) naming each setting that differs between the checkpoint's training config
    ``saved`` and the resumed run's ``cfg`` (other than :data:`RESUME_MAY_CHANGE` and the run / validation
    sections): a resumed run would otherwise silently mix two recipes. A changed step count is logged (the
    schedule follows it)."""
    if not saved:  # a checkpoint without its config (written by hand): nothing to compare
        return
    try:
        old = TrainConfig.from_dict(saved, source=str(path))
    except ValueError as exc:  # ConfigError is a ValueError
        log.warning("resume: %s: its training settings cannot be read (%s); not compared", path, exc)
        return
    paths = [p for p, _, _ in leaves(TrainConfig)]

    def value(c: TrainConfig, p: str) -> object:  # tuples and lists alike (a YAML file or a checkpoint has lists)
        return json.loads(json.dumps(functools.reduce(getattr, p.split("."), c), default=str))

    before, now = {p: value(old, p) for p in paths}, {p: value(cfg, p) for p in paths}
    changed = [p for p in paths if before[p] != now[p] and p not in RESUME_MAY_CHANGE
               and not p.startswith(("run.", "validation."))]
    if changed:
        listing = "; ".join(f"{p}: {before[p]!r} in the checkpoint, {now[p]!r} now" for p in changed)
        raise ConfigError(f"{path} was trained with other settings ({listing}); resume with the checkpoint's "
                          f"settings (its config.yaml) or train into another run folder", field="resume")
    if before["optim.iterations"] != now["optim.iterations"]:
        log.warning("resume: %s: %s steps now (%s before); the learning-rate schedule follows the new count",
                    path, now["optim.iterations"], before["optim.iterations"])


def restore_training_state(run: Run, ckpt: Checkpoint | SharedCheckpoint) -> None:
    """Load a checkpoint's weights, optimiser, scaler, loss buffers, step, best score, NaN streak and this
    rank's RNG into ``run`` (a per-object or shared run and checkpoint, already matched to each other);
    ValueError when the checkpoint holds no resume state or was trained with other settings
    (:func:`check_resume_settings`)."""
    if ckpt.resume is None:
        raise ValueError(f"{run.last_path}: holds no optimiser / RNG state to resume from")
    check_resume_settings(ckpt.config, run.cfg, run.last_path)
    run.model.load_state_dict(ckpt.weights)
    run.optimizer.load_state_dict(ckpt.resume.optimizer)
    run.scaler.load_state_dict(ckpt.resume.scaler)
    run.loss_fn.load_state_dict(ckpt.resume.loss)
    run.step, run.best_score, run.best_key = ckpt.step, ckpt.best_score, ckpt.best_key
    run.nan_streak = ckpt.resume.nan_streak
    restore_rng_state(ckpt.resume.rng, run.ctx)
    log.info("resumed %s at step %d", run.last_path, run.step)


def _wrap(run: Run) -> nn.Module:
    if not run.ctx.enabled:
        return run.model
    model = run.model
    if run.cfg.run.sync_bn and run.device.type == "cuda":
        model = run.model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
    elif run.cfg.run.sync_bn and run.ctx.main:
        log.warning("sync_bn: PyTorch's SyncBatchNorm runs on CUDA only; plain BatchNorm per process on %s",
                    run.device)
    device_ids = [run.device.index] if run.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=device_ids)
