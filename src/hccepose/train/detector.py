"""Training the 2D detector (:mod:`hccepose.detect`) on a BOP training split: ``train_detector(cfg)``.

- Classes are the dataset's obj_ids (or ``cfg.obj_ids``); boxes are scene_gt_info's ``bbox_visib`` of the
  instances visible at least ``min_visib_fract`` (BOP's 0.1); images without such an instance are left out.
- Samples: the image resized by the preset's ``input_scale`` (decoded once and kept in memory with
  ``cache_images``), then albumentations with box parameters: a random scale, a square crop of ``train_crop``
  px holding at least one box (padded where the image is smaller), a colour / blur / noise chain. Boxes cut
  by the crop keep their visible part, and are dropped below a quarter of their area.
- Order: sample k (k = (step x world + rank) x batch + j) is image ``perm_epoch[k mod n]`` with augmentation
  seeded by ``(seed, k)``, so a resumed run sees exactly the batches an uninterrupted one would have.
- The same machinery as pose training, by import: torchrun DDP (:mod:`.distributed`), AMP and fused Adam
  (:mod:`.precision`), the warm-up + cosine learning rate and the time budget (:mod:`.schedule`),
  metrics.jsonl + TensorBoard and the progress bar with ETA (:mod:`.logs`).
- Settings: :class:`hccepose.train.config.DetectorTrainConfig`.
- Checkpoint: ``RUN/detector.pt``, written atomically every ``checkpoint_interval`` steps and at the end (a
  dict: format, config (the network's, with obj_ids and preset), train settings, model, optimizer, step,
  status, dataset); ``resume`` continues from it.
- SIGTERM / Ctrl-C (:mod:`.stop`): the loop ends after the step in flight, the final checkpoint is written with
  status "stopped" and metrics.jsonl gets a ``stopped`` record (signal, step) before its ``end`` record.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import albumentations as A
import cv2
import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset, Sampler

from hccepose.bop import BopDataset
from hccepose.core.errors import ConfigError, RunError
from hccepose.core.images import normalise_images
from hccepose.core.threads import ThreadGovernor
from hccepose.data.augment import seed_ops
from hccepose.detect.checkpoint import CHECKPOINT_NAME, load_detector_checkpoint, save_detector_checkpoint
from hccepose.detect.network import DetectorConfig, build_detector, load_pretrained_backbone, preset_config
from hccepose.detect.targets import detection_loss, encode_targets
from hccepose.train.config import DetectorTrainConfig
from hccepose.train.distributed import (
    DistContext,
    all_true,
    barrier,
    close_distributed,
    init_distributed,
    resolve_device,
)
from hccepose.train.logs import MetricsLogger, ProgressBar
from hccepose.train.precision import adam_optimizer, amp_enabled, autocast_context
from hccepose.train.schedule import lr_factor, progress
from hccepose.train.stop import StopRequest, stop_on_signals

log = logging.getLogger(__name__)


class RunExistsError(ConfigError, FileExistsError):
    """A fresh run asked for in a folder that holds a checkpoint already (field ``resume``: resume it instead)."""


@dataclass
class DetectorTrainResult:
    """Where a run wrote, how far it got and why it stopped."""

    run_dir: Path
    checkpoint: Path
    steps: int
    status: str  # "completed" | "time_budget" | "stopped" (a signal: stop_signal)
    final_loss: float | None
    seconds: float
    history: list[dict]
    stop_signal: str | None = None  # what a "stopped" run stopped on ("SIGTERM", "SIGINT"; "peer": another rank)


@dataclass
class ImageRecord:
    """One training image: where it is and its boxes (x1, y1, x2, y2 at full resolution) and class indices."""

    scene_id: int
    im_id: int
    path: Path
    boxes: np.ndarray
    classes: np.ndarray


def collect_images(dataset: BopDataset, split: str, obj_ids: Sequence[int],
                   min_visib_fract: float = 0.1) -> list[ImageRecord]:
    """The images of ``split`` holding at least one instance of ``obj_ids`` visible >= ``min_visib_fract``."""
    index = {o: k for k, o in enumerate(obj_ids)}
    out = []
    for scene in dataset.split(split).scenes():
        for im_id in scene.image_ids:
            boxes, classes = [], []
            for gt, info in zip(scene.gt(im_id), scene.gt_info(im_id)):
                x, y, w, h = info.bbox_visib
                if gt.obj_id in index and info.visib_fract >= min_visib_fract and w > 0 and h > 0:
                    boxes.append((x, y, x + w, y + h))
                    classes.append(index[gt.obj_id])
            if boxes:
                out.append(ImageRecord(scene.scene_id, im_id, scene.rgb_path(im_id),
                                       np.asarray(boxes, np.float32), np.asarray(classes, np.int64)))
    return out


def read_scaled(path: Path, scale: float) -> np.ndarray:
    """An RGB image file resized by ``scale`` (area interpolation when shrinking)."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"cannot read image {path}")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if scale != 1.0:
        size = (max(1, round(rgb.shape[1] * scale)), max(1, round(rgb.shape[0] * scale)))
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    return rgb


def build_box_augmentation(crop: int, scale_range: tuple[float, float]) -> A.Compose:
    """Scale, a crop of ``crop`` x ``crop`` holding a box (padded first), colour / blur / noise; boxes follow
    (pascal_voc, clipped; dropped below a quarter of their area)."""
    lo, hi = scale_range
    ops = [
        A.RandomScale(scale_limit=(lo - 1.0, hi - 1.0), p=1.0),
        A.PadIfNeeded(min_height=crop, min_width=crop, position="random", border_mode=cv2.BORDER_CONSTANT, fill=0),
        A.AtLeastOneBBoxRandomCrop(height=crop, width=crop, p=1.0),
        A.RandomBrightnessContrast(brightness_limit=0.25, contrast_limit=0.3, p=0.7),
        A.HueSaturationValue(hue_shift_limit=8, sat_shift_limit=25, val_shift_limit=15, p=0.5),
        A.GaussianBlur(blur_limit=0, sigma_limit=(0.1, 1.2), p=0.3),
        A.GaussNoise(std_range=(0.01, 0.05), p=0.3),
    ]
    boxes = A.BboxParams(format="pascal_voc", label_fields=["classes"], min_visibility=0.25, clip=True,
                         filter_invalid_bboxes=True)
    return A.Compose(ops, bbox_params=boxes, seed=0)


class DetectorSamples(Dataset):
    """Training samples keyed by stream position k: (uint8 image [S, S, 3], heat, boxes, weight) targets."""

    def __init__(self, records: list[ImageRecord], net_cfg: DetectorConfig, cfg: DetectorTrainConfig) -> None:
        self.records, self.net_cfg, self.seed = records, net_cfg, cfg.seed
        self.chain = build_box_augmentation(net_cfg.train_crop, cfg.scale_range)
        self.cache: list[np.ndarray] | None = None
        if cfg.cache_images:
            self.cache = [read_scaled(r.path, net_cfg.input_scale) for r in records]

    def __len__(self) -> int:
        return len(self.records)

    def image(self, i: int) -> np.ndarray:
        return self.cache[i] if self.cache is not None else read_scaled(self.records[i].path,
                                                                        self.net_cfg.input_scale)

    def __getitem__(self, key: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n = len(self.records)
        epoch, pos = divmod(int(key), n)
        i = int(np.random.default_rng((self.seed, epoch)).permutation(n)[pos])
        rec, rng = self.records[i], np.random.default_rng((self.seed, 1, int(key)))
        seed_ops(self.chain, rng)
        out = self.chain(image=self.image(i), bboxes=rec.boxes * self.net_cfg.input_scale, classes=rec.classes)
        s, c = self.net_cfg.train_crop, self.net_cfg.stride
        t = encode_targets(np.asarray(out["bboxes"]).reshape(-1, 4), np.asarray(out["classes"], np.int64),
                           self.net_cfg.num_classes, (s // c, s // c), c)
        return np.ascontiguousarray(out["image"]), t.heat, t.boxes, t.weight


class StreamBatches(Sampler[list[int]]):
    """Batches of stream positions for steps ``start`` .. ``stop - 1`` of one rank."""

    def __init__(self, start: int, stop: int, batch: int, rank: int, world: int) -> None:
        self.start, self.stop, self.batch, self.rank, self.world = start, stop, batch, rank, world

    def __iter__(self) -> Iterator[list[int]]:
        for step in range(self.start, self.stop):
            base = (step * self.world + self.rank) * self.batch
            yield list(range(base, base + self.batch))

    def __len__(self) -> int:
        return max(0, self.stop - self.start)


def _collate(items: list) -> list[torch.Tensor]:
    return [torch.from_numpy(np.stack(col)) for col in zip(*items)]


def _resolve_obj_ids(dataset: BopDataset, cfg: DetectorTrainConfig) -> tuple[int, ...]:
    known = sorted(dataset.models_info)
    if cfg.obj_ids is None:
        return tuple(known)
    missing = sorted(set(cfg.obj_ids) - set(known))
    if missing:
        raise ConfigError(f"{missing} are not objects of {dataset.root} (its obj_ids: {known})", field="obj_ids")
    return tuple(sorted(set(cfg.obj_ids)))


def _setup_model(cfg: DetectorTrainConfig, net_cfg: DetectorConfig, device: torch.device
                 ) -> tuple[torch.nn.Module, torch.optim.Optimizer, int, dict | None]:
    """The network and optimiser, restored from RUN/detector.pt when resuming (its step and record)."""
    net = build_detector(net_cfg)
    ckpt = None
    path = Path(cfg.out) / CHECKPOINT_NAME
    if path.is_file():
        ckpt = load_detector_checkpoint(path)
        if ckpt["config"] != net_cfg:
            raise ValueError(f"{path} was trained with {ckpt['config']}; this run asks for {net_cfg} (train into "
                             f"another run folder, or with the same preset and obj_ids)")
        net.load_state_dict(ckpt["model"])
    elif cfg.pretrained_backbone:
        load_pretrained_backbone(net, cfg.pretrained_backbone)
    net = net.to(device, memory_format=torch.channels_last)
    opt = adam_optimizer(net.parameters(), cfg.lr, device)
    step = 0
    if ckpt is not None:
        if ckpt.get("optimizer"):
            opt.load_state_dict(ckpt["optimizer"])
        step = int(ckpt["step"])
    return net, opt, step, ckpt


def train_detector(cfg: DetectorTrainConfig, resume: bool = False) -> DetectorTrainResult:
    """Train a detector as ``cfg`` says (see the module docstring). ``resume``: continue from RUN/detector.pt;
    without it an existing checkpoint there is an error (:class:`RunExistsError`, a FileExistsError)."""
    t0 = time.monotonic()
    run_dir = Path(cfg.out)
    if not resume and (run_dir / CHECKPOINT_NAME).exists():
        raise RunExistsError(f"{run_dir / CHECKPOINT_NAME} exists: resume to continue it, or train into another "
                             f"run folder", field="resume")
    dataset = BopDataset(cfg.dataset)
    obj_ids = _resolve_obj_ids(dataset, cfg)
    net_cfg = preset_config(cfg.preset, obj_ids)
    ctx = init_distributed(cfg.device)
    try:
        device = resolve_device(cfg.device, ctx.local_rank)
        torch.manual_seed(cfg.seed)
        net, opt, step, _ = _setup_model(cfg, net_cfg, device)
        if step >= cfg.iterations:
            log.info("%s is at step %d of %d: nothing to do", run_dir, step, cfg.iterations)
        records = collect_images(dataset, cfg.split, obj_ids, cfg.min_visib_fract)
        if not records:
            raise ValueError(f"{cfg.dataset} split {cfg.split!r} has no image with an instance of {list(obj_ids)} "
                             f"visible >= {cfg.min_visib_fract}")
        samples = DetectorSamples(records, net_cfg, cfg)
        if ctx.enabled:
            if device.type == "cuda":
                net = torch.nn.SyncBatchNorm.convert_sync_batchnorm(net)
            net = DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None)
        loader = DataLoader(samples, batch_sampler=StreamBatches(step, cfg.iterations, cfg.batch_size, ctx.rank,
                                                                 ctx.world),
                            num_workers=cfg.workers, collate_fn=_collate, persistent_workers=False)
        meta = {"dataset": str(cfg.dataset), "split": cfg.split, "train": cfg.to_dict(),
                "n_images": len(records), "world": ctx.world}
        if ctx.main:
            run_dir.mkdir(parents=True, exist_ok=True)
            log.info("detector: %d images of %s/%s, objects %s, preset %s, from step %d", len(records),
                     cfg.dataset, cfg.split, list(obj_ids), cfg.preset, step)
        history, status, loss_value = [], "completed", None
        logger = MetricsLogger(run_dir, cfg.tensorboard, ctx.main)
        bar = ProgressBar(cfg.progress and ctx.main, cfg.iterations, step, "detector",
                          log_seconds=30.0 if ctx.main else None, budget_minutes=cfg.minutes)
        governor = ThreadGovernor(fixed=cfg.threads) if device.type == "cpu" else None
        amp = amp_enabled(cfg.amp, device)
        window, t_run, bad_in_row, stop_signal = [], time.monotonic(), 0, None
        net.train()
        with stop_on_signals() as stop:
            for images, heat, boxes, weight in loader:
                frac = progress(step, time.monotonic() - t_run, cfg, ctx, device)
                if cfg.minutes is not None and frac >= 1.0:  # the same on every rank (progress is all-reduced)
                    status = "time_budget"
                    break
                if _stop_asked(stop, ctx, device):
                    status, stop_signal = "stopped", stop.signal or "peer"
                    break
                for g in opt.param_groups:
                    g["lr"] = cfg.lr * lr_factor(cfg, step, frac)
                losses = _train_step(net, opt, (images, heat, boxes, weight), net_cfg, cfg, device, amp, ctx)
                step += 1
                if losses is None:  # the batch is used up without an update (a resumed run skips it too)
                    bad_in_row += 1
                    if bad_in_row >= 10:
                        raise RunError(f"detector training diverged: 10 non-finite losses in a row by step {step}")
                    continue
                bad_in_row = 0
                window.append(losses)
                if governor is not None:
                    governor.step_done()
                if step % cfg.log_interval == 0 or step == cfg.iterations:
                    rec = {"kind": "train", "step": step, "lr": opt.param_groups[0]["lr"],
                           "seconds": time.monotonic() - t0,
                           **{k: float(np.mean([w[k] for w in window])) for k in window[0]}}
                    loss_value = rec["loss"]
                    history.append(rec)
                    logger.write(rec)
                    window = []
                bar.update(window[-1]["loss"] if window else loss_value)
                if step % cfg.checkpoint_interval == 0 and ctx.main:
                    _save(run_dir, net, opt, net_cfg, step, "running", meta)
        bar.close()
        if ctx.main:
            _save(run_dir, net, opt, net_cfg, step, status, meta)
        if status == "stopped":
            logger.write({"kind": "stopped", "step": step, "signal": stop_signal})
            log.warning("detector training stopped by %s at step %d: %s written", stop_signal, step,
                        run_dir / CHECKPOINT_NAME)
        logger.write({"kind": "end", "step": step, "status": status, "seconds": time.monotonic() - t0})
        logger.close()
        barrier(ctx)
        return DetectorTrainResult(run_dir, run_dir / CHECKPOINT_NAME, step, status, loss_value,
                                   time.monotonic() - t0, history, stop_signal)
    finally:
        close_distributed(ctx)


def _stop_asked(stop: StopRequest, ctx: DistContext, device: torch.device) -> bool:
    """True when a stop signal reached this process (under DDP: any rank, so that all stop together)."""
    if ctx.enabled:
        return not all_true(stop.signal is None, ctx, device)
    return stop.signal is not None


def _train_step(net: torch.nn.Module, opt: torch.optim.Optimizer, batch: list[torch.Tensor],
                net_cfg: DetectorConfig, cfg: DetectorTrainConfig, device: torch.device, amp: bool,
                ctx: DistContext) -> dict[str, float] | None:
    """One optimiser step on a batch (images, heat, boxes, weight); None (no update, a warning) when the loss
    is not finite on some rank."""
    images, heat, boxes, weight = (t.to(device, non_blocking=True) for t in batch)
    with autocast_context(device, amp):
        heat_logits, dist = net(normalise_images(images, channels_last=True))
    losses = detection_loss(heat_logits, dist, heat, boxes, weight, net_cfg.stride, cfg.box_weight)
    opt.zero_grad(set_to_none=True)
    if not all_true(bool(torch.isfinite(losses["loss"])), ctx, device):
        log.warning("non-finite detector loss: step skipped")
        return None
    losses["loss"].backward()
    opt.step()
    return {k: float(v.detach()) for k, v in losses.items()}


def _save(run_dir: Path, net: torch.nn.Module, opt: torch.optim.Optimizer, net_cfg: DetectorConfig, step: int,
          status: str, meta: dict) -> None:
    model = net.module if isinstance(net, DistributedDataParallel) else net
    save_detector_checkpoint(run_dir / CHECKPOINT_NAME, model, net_cfg, step=step, status=status,
                             optimizer=opt.state_dict(), meta=meta)
