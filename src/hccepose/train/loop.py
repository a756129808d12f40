"""Training one HccePose(BF) network for one object: the loop, AMP, DDP, validation, checkpoints, resume, logs.

``train(cfg) -> TrainResult`` runs on a CPU or a GPU (AMP: float16 on CUDA, bfloat16 on a CPU with AMX or
AVX512-BF16) and, started under ``torchrun``, as one process of a DistributedDataParallel job (NCCL on GPUs,
gloo on CPUs). ``cfg.batch_size`` is per process.

- Data order: :class:`hccepose.data.StepSampler` (step k of rank r takes fixed stream positions), samples
  seeded by ``(seed, epoch, index)``; a resumed run therefore sees exactly the batches an uninterrupted run
  would have seen.
- Checkpoints (``RUN_DIR/last.pt`` every ``checkpoint_interval`` steps and at the end, ``best.pt`` on the best
  validation score) are written to a temporary file then ``os.replace``'d. They hold the model, optimiser,
  AMP scaler, loss histogram buffers, step, RNG states, the config, and what inference needs (object id,
  ModelInfo box and symmetries, codec scheme / levels, network config); :func:`load_checkpoint` rebuilds the
  network from one on a CPU-only machine.
- ``resume=True`` continues from ``RUN_DIR/last.pt``; on a CPU with a fixed seed the result is bit-for-bit
  that of an uninterrupted run.
- Validation every ``val_interval`` steps on a held-out split or held-out scenes: mask IoU, bit accuracy,
  coordinate accuracy at 2/5/10 % of the diameter and ADD(-S) (0.1 d) through :func:`hccepose.pnp.solver.solve_pose`.
  The score (ADD(-S) recall, else mean 5 % coordinate accuracy; ties go to the 5 % coordinate accuracy, then
  the loss) picks ``best.pt``.
- Logs: a tqdm bar (ETA, loss), ``metrics.jsonl`` (one JSON object per log line, ``"kind": "train"|"val"``)
  and TensorBoard event files under ``RUN_DIR/tb``.
- A NaN/inf loss skips the step (no update; BatchNorm statistics and the loss histogram restored) with a
  warning; ``max_bad_steps`` in a row stop the run
  (status ``"diverged"``, last.pt still written from the last good state).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import os
import random
import time
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader

from hccepose.bop import BopDataset
from hccepose.bop.models_dir import load_models_dir
from hccepose.config import TrainConfig
from hccepose.core import codec
from hccepose.core.geometry import CropBox, crop_pixel_grid
from hccepose.core.model_info import ModelInfo
from hccepose.data import CropDataset, CropSettings, StepSampler, collect_instances, worker_init
from hccepose.mesh import Mesh
from hccepose.model import HierarchicalLoss, NetworkConfig, build_network, split_output
from hccepose.model.network import PRESETS

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "hccepose-checkpoint"
CHECKPOINT_VERSION = 1
THRESHOLDS_PERCENT = (2, 5, 10)


@dataclass
class TrainResult:
    """What a run did: where it wrote, how far it got and why it stopped."""

    run_dir: Path
    steps: int
    status: str  # "completed" | "time_budget" | "diverged"
    last_checkpoint: Path | None
    best_checkpoint: Path | None
    best_score: float | None
    final_loss: float | None
    seconds: float
    history: list[dict] = field(default_factory=list)  # train log records
    val_history: list[dict] = field(default_factory=list)
    skipped_steps: int = 0
    model: nn.Module | None = None  # the trained network (unwrapped, on the training device)


# ------------------------------------------------------------------------------------------------ setup


def network_config(cfg: TrainConfig) -> NetworkConfig:
    """The preset's NetworkConfig with cfg's sizes / levels / scheme / ``network`` overrides applied."""
    if cfg.preset not in PRESETS:
        raise ValueError(f"TrainConfig.preset must be one of {sorted(PRESETS)}, got {cfg.preset!r}")
    changes: dict[str, Any] = {k: getattr(cfg, k) for k in ("input_size", "output_size", "levels", "scheme")
                               if getattr(cfg, k) is not None}
    if cfg.input_size is not None and cfg.output_size is None:
        changes["output_size"] = cfg.input_size // 2
    names = {f.name for f in dataclasses.fields(NetworkConfig)}
    bad = sorted(set(cfg.network) - names)
    if bad:
        raise ValueError(f"TrainConfig.network: unknown NetworkConfig field(s) {bad}; known: {sorted(names)}")
    changes.update(cfg.network)
    return dataclasses.replace(PRESETS[cfg.preset], **changes)


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """"auto" -> CUDA when available (this rank's GPU under DDP), else CPU."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"device {name!r} asked for but CUDA is not available on this machine")
        return torch.device(name if ":" in name else f"cuda:{local_rank}")
    return torch.device("cpu")


def info_to_dict(info: ModelInfo) -> dict[str, Any]:
    """A ModelInfo as plain lists (what a checkpoint stores)."""
    return {"diameter": float(info.diameter), "min_xyz": [float(v) for v in info.min_xyz],
            "size_xyz": [float(v) for v in info.size_xyz],
            "symmetries_discrete": [np.asarray(s, dtype=float).reshape(4, 4).tolist()
                                    for s in info.symmetries_discrete],
            "symmetries_continuous": [{"axis": [float(v) for v in s.axis], "offset": [float(v) for v in s.offset]}
                                      for s in info.symmetries_continuous]}


def info_from_dict(d: dict[str, Any]) -> ModelInfo:
    return ModelInfo(diameter=d["diameter"], min_xyz=np.asarray(d["min_xyz"]), size_xyz=np.asarray(d["size_xyz"]),
                     symmetries_discrete=[np.asarray(s) for s in d["symmetries_discrete"]],
                     symmetries_continuous=[dict(axis=np.asarray(s["axis"]), offset=np.asarray(s["offset"]))
                                            for s in d["symmetries_continuous"]])


def crop_settings(cfg: TrainConfig, net: NetworkConfig, train: bool) -> CropSettings:
    return CropSettings(input_size=net.input_size, output_size=net.output_size, scheme=net.scheme, levels=net.levels,
                        crop_scale=cfg.crop_scale, dzi=cfg.dzi and train, dzi_shift=cfg.dzi_shift,
                        dzi_scale=tuple(cfg.dzi_scale), augment=cfg.augment and train, augment_p=cfg.augment_p,
                        cache_images=cfg.cache_images and train)


def load_object(dataset: BopDataset, obj_id: int) -> tuple[Mesh, ModelInfo]:
    """The mesh and ModelInfo of obj_id from the dataset's models/ folder (ValueError naming the folder)."""
    meshes, infos = load_models_dir(dataset.models_dir)
    if obj_id not in meshes or obj_id not in infos:
        raise ValueError(f"{dataset.models_dir}: no model for obj_id {obj_id} (found {sorted(meshes)})")
    return meshes[obj_id], infos[obj_id]


def build_datasets(cfg: TrainConfig, net: NetworkConfig, mesh: Mesh, info: ModelInfo,
                   dataset: BopDataset) -> tuple[CropDataset, CropDataset | None]:
    """Training crops (DZI + augmentation) and validation crops (neither; None when no validation set)."""
    val_scenes = set(cfg.val_scenes)
    if cfg.scenes is not None and val_scenes & set(cfg.scenes):
        raise ValueError(f"TrainConfig: validation scenes {sorted(val_scenes & set(cfg.scenes))} are also "
                         f"training scenes")
    if cfg.val_split is not None and cfg.val_split == cfg.split and not val_scenes:
        raise ValueError(f"TrainConfig.val_split {cfg.val_split!r} is the training split: name held-out scenes "
                         f"with val_scenes instead (validation must never see training images)")
    train_inst = collect_instances(dataset, cfg.split, cfg.obj_id, cfg.min_visib_fract, scenes=cfg.scenes,
                                   exclude_scenes=val_scenes if cfg.val_split in (None, cfg.split) else ())
    train_ds = CropDataset(train_inst, mesh, info, crop_settings(cfg, net, True), seed=cfg.seed)
    val_ds = None
    if cfg.val_split is not None or val_scenes:
        split = cfg.val_split or cfg.split
        val_inst = collect_instances(dataset, split, cfg.obj_id, cfg.min_visib_fract,
                                     scenes=sorted(val_scenes) if val_scenes else None)
        if len(val_inst) > cfg.val_max_instances:  # a fixed, evenly spread subset
            pick = np.linspace(0, len(val_inst) - 1, cfg.val_max_instances).round().astype(int)
            val_inst = [val_inst[i] for i in pick]
        val_ds = CropDataset(val_inst, mesh, info, crop_settings(cfg, net, False), seed=cfg.seed)
    return train_ds, val_ds


@dataclass
class _Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    owns_group: bool = False

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_distributed(device_name: str) -> _Dist:
    """Join the process group torchrun describes in the environment (WORLD_SIZE > 1); no-op otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Dist()
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    owns = False
    if not dist.is_initialized():
        use_cuda = device_name.startswith("cuda") or (device_name == "auto" and torch.cuda.is_available())
        if use_cuda:
            torch.cuda.set_device(local_rank)
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
        owns = True
    return _Dist(rank=dist.get_rank(), world=dist.get_world_size(), local_rank=local_rank, owns_group=owns)


def _all_true(flag: bool, ctx: _Dist, device: torch.device) -> bool:
    """True when flag holds on every rank (one tiny all-reduce under DDP)."""
    if not ctx.enabled:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MIN)
    return bool(t.item() > 0.5)


# ------------------------------------------------------------------------------------------ checkpoints


def atomic_save(obj: Any, path: Path) -> Path:
    """torch.save to ``path.tmp`` then os.replace (a killed run never leaves a half-written checkpoint)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def _rng_state() -> dict[str, Any]:
    state = {"torch": torch.get_rng_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        with contextlib.suppress(RuntimeError, IndexError):
            torch.cuda.set_rng_state_all(state["cuda"])


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> tuple[nn.Module, dict[str, Any]]:
    """A checkpoint's network (eval mode, on ``device``) and its meta: ``obj_id``, ``info`` (ModelInfo),
    ``network`` (NetworkConfig), ``scheme``, ``levels``, ``input_size``, ``output_size``, ``crop_scale``,
    ``config`` (TrainConfig), ``step``, ``best_score``, ``val`` (last validation metrics), ``decode_levels``
    (the code levels to decode, :func:`select_decode_levels`; None: all) and ``raw`` (the dict).
    Loaded with ``weights_only=True``: a checkpoint holds tensors and plain Python values only, no code."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, OSError, EOFError, ValueError) as e:
        raise ValueError(f"checkpoint {path} cannot be read: {e}") from e
    if not isinstance(raw, dict) or raw.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint {path}: not an hccepose checkpoint (missing format tag)")
    net_cfg = NetworkConfig(**{**raw["network"], "pretrained": None})
    model = build_network(net_cfg)
    model.load_state_dict(raw["model"])
    model.to(device).eval()
    meta = {
        "obj_id": int(raw["obj_id"]), "info": info_from_dict(raw["model_info"]), "network": net_cfg,
        "scheme": net_cfg.scheme, "levels": net_cfg.levels, "input_size": net_cfg.input_size,
        "output_size": net_cfg.output_size, "crop_scale": float(raw["crop_scale"]),
        "config": TrainConfig.from_dict(raw["config"], source=f"checkpoint {path}"), "step": int(raw["step"]),
        "best_score": raw.get("best_score"), "val": raw.get("val"), "raw": raw,
        "decode_levels": raw.get("decode_levels"),
    }
    return model, meta


# ------------------------------------------------------------------------------------------- validation


def _symmetric_points(mesh: Mesh, n: int = 1000) -> np.ndarray:
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if len(v) <= n:
        return v
    return v[np.linspace(0, len(v) - 1, n).round().astype(int)]


@torch.no_grad()
def evaluate_crops(model: nn.Module, dataset: CropDataset, loss_fn: HierarchicalLoss | None, device: torch.device,
                   batch_size: int = 8, pnp: bool = True, seed: int = 0, amp: bool = False) -> dict[str, float]:
    """Metrics of ``model`` on every sample of ``dataset`` (epoch 0): loss, mask IoU (predicted vs GT visible
    mask), bit accuracy (on GT silhouette pixels), front/back coordinate accuracy at 2/5/10 % of the diameter
    (on predicted-mask AND silhouette pixels) and, with ``pnp``, ADD(-S) recall at 0.1 d through
    :func:`hccepose.pnp.solver.solve_pose` on the crop's pixel grid."""
    was_training = model.training
    model.eval()
    if loss_fn is not None:
        loss_fn.eval()
    info, s = dataset.info, dataset.settings
    scheme, levels = s.scheme, s.levels
    channels = codec.code_channels(scheme, levels)
    solve_pose = add_fn = None
    if pnp:
        try:
            from hccepose.evaluate.pose_errors import add, adi
            from hccepose.pnp.solver import solve_pose
            add_fn = adi if info.is_symmetric else add
        except ImportError as e:  # pnp not available: the other metrics still run
            log.warning("validation without ADD(-S): %s", e)
            solve_pose = None
    points = _symmetric_points(dataset.mesh)
    rng = np.random.default_rng([seed, 1])
    sums: dict[str, float] = {}
    n_inst = 0
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    for batch in loader:
        image = batch["image"].to(device)
        with autocast_context(device, amp):
            out = model(image)
        out = out.float()
        gt_mask = batch["mask"].to(device)
        if loss_fn is not None:
            loss, _ = loss_fn(out, gt_mask, batch["front_codes"].to(device), batch["back_codes"].to(device))
            sums["loss"] = sums.get("loss", 0.0) + float(loss) * len(image)
        mask_logit, front, back = split_output(out, channels)
        pred_mask = (torch.sigmoid(mask_logit[:, 0]) >= 0.5).cpu().numpy()
        codes = torch.sigmoid(torch.stack([front, back], 1)).permute(0, 1, 3, 4, 2).cpu()  # [B, 2, h, w, C]
        gt_codes = torch.stack([batch["front_codes"], batch["back_codes"]], 1).permute(0, 1, 3, 4, 2)
        sil = batch["label_mask"].numpy() > 0.5
        vis = gt_mask.cpu().numpy() > 0.5
        xyz_pred = codec.denormalise(codec.decode(codes.double().numpy(), scheme, levels), info)  # [B,2,h,w,3]
        xyz_gt = codec.denormalise(torch.stack([batch["front_xyz"], batch["back_xyz"]], 1)
                                   .permute(0, 1, 3, 4, 2).double().numpy(), info)
        bits_ok = (codec.code_bits(codes, scheme, levels) == codec.code_bits(gt_codes, scheme, levels)).numpy()
        for b in range(len(image)):
            inter = np.count_nonzero(pred_mask[b] & vis[b])
            union = np.count_nonzero(pred_mask[b] | vis[b])
            sums["mask_iou"] = sums.get("mask_iou", 0.0) + (inter / union if union else 1.0)
            if sil[b].any():
                sums["bit_acc"] = sums.get("bit_acc", 0.0) + float(bits_ok[b][:, sil[b]].mean())
            both = pred_mask[b] & sil[b]
            for k, surface in enumerate(("front", "back")):
                err = np.linalg.norm(xyz_pred[b, k][both] - xyz_gt[b, k][both], axis=-1)
                for p in THRESHOLDS_PERCENT:
                    acc = float(np.mean(err < p / 100.0 * info.diameter)) if err.size else 0.0
                    sums[f"coord_{surface}_{p}"] = sums.get(f"coord_{surface}_{p}", 0.0) + acc
            if solve_pose is not None:
                meta = batch["meta"]
                crop = CropBox(*(float(v) for v in meta["crop"][b]))
                grid = crop_pixel_grid(crop, s.output_size)
                K = meta["K"][b].numpy()
                ok = 0.0
                if pred_mask[b].sum() >= 6:
                    res = solve_pose(pred_mask[b], xyz_pred[b, 0], xyz_pred[b, 1], grid, K, rng=rng)
                    if res.success:
                        e = add_fn(res.R, res.t, meta["R"][b].numpy(), meta["t"][b].numpy(), points)
                        ok = float(e < 0.1 * info.diameter)
                sums["add_s"] = sums.get("add_s", 0.0) + ok
            n_inst += 1
    metrics = {k: float(v) / max(n_inst, 1) for k, v in sums.items()}
    metrics["instances"] = float(n_inst)
    metrics["coord_5"] = 0.5 * (metrics.get("coord_front_5", 0.0) + metrics.get("coord_back_5", 0.0))
    metrics["score"] = metrics["add_s"] if "add_s" in metrics else metrics["coord_5"]
    model.train(was_training)
    if loss_fn is not None:
        loss_fn.train(was_training)
    return metrics


@torch.no_grad()
def select_decode_levels(model: nn.Module, dataset: CropDataset, device: torch.device, batch_size: int = 16,
                         max_instances: int = 64, threshold_percent: float = 5.0) -> tuple[int, list[float]]:
    """How many code levels to decode: the count whose decoded front/back coordinates most often fall within
    ``threshold_percent`` of the diameter of the rendered truth, on up to ``max_instances`` crops of
    ``dataset`` (evenly spread, epoch 0; ties go to more levels).

    A network trained to the end decodes best from all its levels; one stopped early (a CPU budget) still
    outputs noise at its fine levels, which scatters the decoded points by up to the bin of the last good
    level. Returns (levels, accuracy per level count 1..L); cce has one level: (1, [accuracy]).
    """
    was_training = model.training
    model.eval()
    s, info = dataset.settings, dataset.info
    channels = codec.code_channels(s.scheme, s.levels)
    counts = 1 if s.scheme == "cce" else s.levels
    pick = np.unique(np.linspace(0, len(dataset) - 1, min(max_instances, len(dataset))).round().astype(int))
    hits, total = np.zeros(counts), 0
    for start in range(0, len(pick), batch_size):
        batch = torch.utils.data.default_collate([dataset[int(i)] for i in pick[start:start + batch_size]])
        _, front, back = split_output(model(batch["image"].to(device)).float(), channels)
        codes = torch.sigmoid(torch.stack([front, back], 1)).permute(0, 1, 3, 4, 2).double().cpu().numpy()
        sil = batch["label_mask"].numpy() > 0.5  # [B, h, w]
        gt = codec.denormalise(torch.stack([batch["front_xyz"], batch["back_xyz"]], 1)
                               .permute(0, 1, 3, 4, 2).double().numpy(), info)  # [B, 2, h, w, 3]
        both = np.stack([sil, sil], 1)
        total += int(both.sum())
        for k in range(counts):
            use = None if s.scheme == "cce" else k + 1
            xyz = codec.denormalise(codec.decode(codes, s.scheme, s.levels, use_levels=use), info)
            err = np.linalg.norm(xyz[both] - gt[both], axis=-1)
            hits[k] += np.count_nonzero(err < threshold_percent / 100.0 * info.diameter)
    model.train(was_training)
    accuracy = (hits / max(total, 1)).tolist()
    best = max(range(counts), key=lambda k: (accuracy[k], k))
    return best + 1, accuracy


# ------------------------------------------------------------------------------------------------- loop


def adam_optimizer(params, lr: float, device: torch.device) -> torch.optim.Adam:
    """Adam as training uses it: the fused kernel where PyTorch has one (CPU and CUDA; one step of the lite
    network 4.1 -> 1.2 ms on 2 CPU cores, ``benchmarks/train_speed.py``), else the per-tensor loop."""
    return torch.optim.Adam(params, lr=lr, fused=device.type in ("cpu", "cuda"))


def cpu_has_fast_bf16() -> bool:
    """Whether this CPU multiplies bfloat16 natively (AMX tiles or AVX512-BF16), so that bfloat16 autocast
    speeds training up (``benchmarks/train_speed.py`` on a 2-core AMX machine: 1.3x lite, 1.6x small, 2.9x
    resnet34); other CPUs have no bfloat16 matrix units, and their runs stay in float32."""
    probes = [getattr(torch.cpu, name, None) for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")]
    try:
        return any(bool(probe()) for probe in probes if probe is not None)
    except (RuntimeError, AttributeError):  # private torch probes: absent or failing means no
        return False


def amp_enabled(cfg: TrainConfig, device: torch.device) -> bool:
    """Mixed precision for this run: ``cfg.amp`` on CUDA (float16), or on a CPU with fast bfloat16."""
    return cfg.amp and (device.type == "cuda" or (device.type == "cpu" and cpu_has_fast_bf16()))


def autocast_context(device: torch.device, amp: bool):
    """float16 autocast on CUDA, bfloat16 on a CPU (the loss is computed in float32 outside)."""
    if amp and device.type in ("cuda", "cpu"):
        return torch.autocast(device.type, dtype=torch.float16 if device.type == "cuda" else torch.bfloat16)
    return contextlib.nullcontext()


class _Logger:
    """metrics.jsonl + TensorBoard (main rank only)."""

    def __init__(self, run_dir: Path, tensorboard: bool, enabled: bool) -> None:
        self.enabled = enabled
        self.writer = None
        if not enabled:
            return
        self.path = run_dir / "metrics.jsonl"
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.writer = SummaryWriter(log_dir=str(run_dir / "tb"))
            except ImportError as e:
                log.warning("no TensorBoard logs: %s", e)

    def write(self, record: dict[str, Any]) -> None:
        if not self.enabled:
            return
        with open(self.path, "a") as f:
            f.write(json.dumps(record) + "\n")
        if self.writer is not None:
            step, kind = record["step"], record["kind"]
            for k, v in record.items():
                if k not in ("step", "kind") and isinstance(v, (int, float)) and math.isfinite(v):
                    self.writer.add_scalar(f"{kind}/{k}", v, step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _projected_total(step: int, steps_done: int, elapsed_s: float, cfg: TrainConfig) -> int:
    """The step count a time-budgeted run will reach at its current pace (so the progress bar's ETA is the
    budget's end, not that of ``iterations``)."""
    if steps_done <= 0 or elapsed_s <= 0:
        return cfg.iterations
    remaining_s = max(cfg.minutes * 60.0 - elapsed_s, 0.0)
    return int(min(cfg.iterations, step + remaining_s * steps_done / elapsed_s))


def lr_factor(cfg: TrainConfig, step: int, progress: float) -> float:
    """The learning-rate multiplier at ``step`` (0-based) with the run ``progress`` in [0, 1] done.

    Linear warm-up over ``warmup_steps``, times 1 (``constant``) or a cosine from 1 down to ``lr_final_factor``
    (``cosine``). ``progress`` is ``step / iterations`` or, for a time-budgeted run, the larger of that and the
    fraction of the budget this process has spent, so the decay ends when the run does (a resumed time-budgeted
    run starts its budget, and so its cosine, anew).
    """
    warm = min(1.0, (step + 1) / cfg.warmup_steps) if cfg.warmup_steps > 0 else 1.0
    if cfg.lr_schedule == "constant":
        return warm
    p = min(max(progress, 0.0), 1.0)
    return warm * (cfg.lr_final_factor + (1.0 - cfg.lr_final_factor) * 0.5 * (1.0 + math.cos(math.pi * p)))


def _progress(step: int, elapsed_s: float, cfg: TrainConfig, ctx: _Dist, device: torch.device) -> float:
    """Fraction of the run done (steps, or the time budget when that is further on); the same on every rank."""
    p = step / cfg.iterations
    if cfg.minutes is not None:
        p = max(p, elapsed_s / (cfg.minutes * 60.0))
        if ctx.enabled:  # every rank must step with the same learning rate
            t = torch.tensor([p], dtype=torch.float64, device=device)
            dist.all_reduce(t, op=dist.ReduceOp.MAX)
            p = float(t.item())
    return p


def _batch_to(batch: dict, device: torch.device) -> dict:
    return {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def train(cfg: TrainConfig, *, resume: bool = False, inject_nan_at: Iterable[int] = ()) -> TrainResult:
    """Train one network as ``cfg`` says (see the module docstring); returns a :class:`TrainResult`.

    ``resume``: continue from ``cfg.out/last.pt`` (a fresh run when it does not exist).
    ``inject_nan_at``: steps whose loss is replaced by NaN (for testing the NaN guard).
    """
    cfg.validate()
    t_start = time.monotonic()
    ctx = _init_distributed(cfg.device)
    try:
        return _train(cfg, ctx, resume, set(int(s) for s in inject_nan_at), t_start)
    finally:
        if ctx.owns_group and dist.is_initialized():
            dist.destroy_process_group()


def _train(cfg: TrainConfig, ctx: _Dist, resume: bool, nan_steps: set[int], t_start: float) -> TrainResult:
    device = resolve_device(cfg.device, ctx.local_rank)
    net_cfg = network_config(cfg)
    run_dir = Path(cfg.out)
    last_path, best_path = run_dir / "last.pt", run_dir / "best.pt"
    if ctx.main:
        run_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed + ctx.rank)
    random.seed(cfg.seed + ctx.rank)

    dataset = BopDataset(cfg.dataset)
    mesh, info = load_object(dataset, cfg.obj_id)
    train_ds, val_ds = build_datasets(cfg, net_cfg, mesh, info, dataset)
    torch.manual_seed(cfg.seed)  # the same initial weights on every rank
    memory_format = torch.channels_last if cfg.channels_last else torch.contiguous_format
    model = build_network(net_cfg).to(device, memory_format=memory_format)
    loss_fn = HierarchicalLoss(net_cfg.scheme, net_cfg.levels, cfg.gamma, cfg.sigma, cfg.window, cfg.weighting,
                               code_mask=cfg.code_mask)
    loss_fn.to(device)
    optimizer = adam_optimizer(model.parameters(), cfg.lr, device)
    use_amp = amp_enabled(cfg, device)
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp and device.type == "cuda")  # bfloat16 needs no scaling

    step, best_score, best_key, nan_streak = 0, None, None, 0
    if resume and last_path.is_file():
        raw = torch.load(last_path, map_location=device, weights_only=True)
        if raw.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{last_path}: not an hccepose checkpoint")
        if int(raw["obj_id"]) != cfg.obj_id or raw["network"] != dataclasses.asdict(net_cfg):
            raise ValueError(f"{last_path}: written for obj_id {raw['obj_id']} / network {raw['network']}, "
                             f"cannot resume with obj_id {cfg.obj_id} / {dataclasses.asdict(net_cfg)}")
        model.load_state_dict(raw["model"])
        optimizer.load_state_dict(raw["optimizer"])
        scaler.load_state_dict(raw["scaler"])
        loss_fn.load_state_dict(raw["loss"])
        step, best_score, nan_streak = int(raw["step"]), raw.get("best_score"), int(raw.get("nan_streak", 0))
        best_key = raw.get("best_key")
        _set_rng_state(raw["rng"][ctx.rank] if ctx.rank < len(raw["rng"]) else raw["rng"][0])
        log.info("resumed %s at step %d", last_path, step)
    elif resume:
        log.warning("--resume: %s does not exist, starting a fresh run", last_path)

    if ctx.enabled:
        if cfg.sync_bn and device.type == "cuda":
            model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        elif cfg.sync_bn and ctx.main:
            log.warning("sync_bn: PyTorch's SyncBatchNorm runs on CUDA only; plain BatchNorm per process on %s",
                        device)
        ddp = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    else:
        ddp = model
    core = model  # unwrapped (SyncBatchNorm-converted modules keep the same state_dict keys)

    sampler = StepSampler(len(train_ds), cfg.batch_size, seed=cfg.seed, rank=ctx.rank, world_size=ctx.world,
                          start_step=step, total_steps=cfg.iterations)
    loader = DataLoader(train_ds, batch_size=cfg.batch_size, sampler=sampler, num_workers=cfg.workers,
                        worker_init_fn=worker_init if cfg.workers > 0 else None, pin_memory=device.type == "cuda",
                        persistent_workers=False, prefetch_factor=4 if cfg.workers > 0 else None)
    logger = _Logger(run_dir, cfg.tensorboard, ctx.main)
    if ctx.main:
        from hccepose.config import save_config

        save_config(cfg, run_dir / "config.yaml")

    def checkpoint(path: Path, val: dict | None = None, gather: bool = True, decode_levels: int | None = None) -> Path:
        """Write a checkpoint (main rank). ``gather`` (collective: every rank must call) stores every rank's RNG."""
        rng_states = [_rng_state()]
        if ctx.enabled and gather:  # every rank's RNG, so that a resumed DDP run continues each rank's stream
            gathered: list[Any] = [None] * ctx.world
            dist.all_gather_object(gathered, rng_states[0])
            rng_states = gathered
        state = {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "step": step, "obj_id": cfg.obj_id,
            "config": cfg.to_dict(), "network": dataclasses.asdict(net_cfg), "model_info": info_to_dict(info),
            "scheme": net_cfg.scheme, "levels": net_cfg.levels, "crop_scale": cfg.crop_scale,
            "model": core.state_dict(), "optimizer": optimizer.state_dict(), "scaler": scaler.state_dict(),
            "loss": loss_fn.state_dict(), "rng": rng_states, "best_score": best_score, "best_key": best_key,
            "nan_streak": nan_streak,
            "val": val, "world_size": ctx.world, "decode_levels": decode_levels,
        }
        if ctx.main:
            atomic_save(state, path)
        return path

    history: list[dict] = []
    val_history: list[dict] = []
    status, final_loss, skipped = "completed", None, 0
    window_stats: dict[str, float] = {}
    window_n, window_t = 0, time.monotonic()
    bar = None
    if ctx.main and cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.iterations, initial=step, desc=f"train obj {cfg.obj_id}", unit="it", dynamic_ncols=True)
    ddp.train()
    loss_fn.train()
    it = iter(loader)
    start_step = step
    state_buffers = [b for b in core.buffers() if b.is_floating_point() or b.dtype == torch.long]
    state_buffers += list(loss_fn.buffers())
    last_val: dict | None = None
    try:
        while step < cfg.iterations:
            if cfg.minutes is not None:
                over = (time.monotonic() - t_start) > cfg.minutes * 60.0
                if not _all_true(not over, ctx, device):
                    status = "time_budget"
                    break
            if cfg.lr_schedule != "constant" or cfg.warmup_steps > 0:
                factor = lr_factor(cfg, step, _progress(step, time.monotonic() - t_start, cfg, ctx, device))
                for group in optimizer.param_groups:
                    group["lr"] = cfg.lr * factor
            batch = _batch_to(next(it), device)
            # BatchNorm running stats and the loss histogram change in forward: keep them to undo a skipped step
            saved = [b.detach().clone() for b in state_buffers]
            with autocast_context(device, use_amp):
                out = ddp(batch["image"].contiguous(memory_format=memory_format))
            loss, stats = loss_fn(out.float(), batch["mask"], batch["front_codes"], batch["back_codes"])
            if step in nan_steps:
                loss = loss * float("nan")
            finite = _all_true(bool(torch.isfinite(loss.detach()).item()), ctx, device)
            optimizer.zero_grad(set_to_none=True)
            if finite:
                scaler.scale(loss).backward()
                scaler.step(optimizer)
                scaler.update()
                nan_streak = 0
                final_loss = stats["loss"]
                for k in ("loss", "mask_loss", "code_loss", "bit_error"):
                    if math.isfinite(stats[k]):
                        window_stats[k] = window_stats.get(k, 0.0) + stats[k]
                window_n += 1
            else:
                with torch.no_grad():
                    for b, kept in zip(state_buffers, saved):
                        b.copy_(kept)
                nan_streak += 1
                skipped += 1
                warnings.warn(f"step {step}: non-finite loss ({stats['loss']}), step skipped "
                              f"({nan_streak} in a row, limit {cfg.max_bad_steps})", RuntimeWarning, stacklevel=1)
                if nan_streak >= cfg.max_bad_steps:
                    status = "diverged"
                    step += 1
                    break
            step += 1
            if bar is not None:
                bar.update(1)
                if cfg.minutes is not None and step % cfg.log_interval == 0:
                    bar.total = _projected_total(step, step - start_step, time.monotonic() - t_start, cfg)
                if final_loss is not None:
                    bar.set_postfix(loss=f"{final_loss:.4f}", refresh=False)
            if step % cfg.log_interval == 0 or step == cfg.iterations:
                now = time.monotonic()
                rec = {"kind": "train", "step": step, "lr": optimizer.param_groups[0]["lr"],
                       "samples_per_s": window_n * cfg.batch_size * ctx.world / max(now - window_t, 1e-9),
                       "elapsed_s": now - t_start, "skipped": skipped}
                rec.update({k: v / max(window_n, 1) for k, v in window_stats.items()})
                if net_cfg.scheme != "cce":
                    rec.update({k: v for k, v in stats.items() if k.startswith("w/front/x/")})
                history.append(rec)
                logger.write(rec)
                window_stats, window_n, window_t = {}, 0, now
            if val_ds is not None and (step % cfg.val_interval == 0 or step == cfg.iterations):
                if ctx.main:
                    last_val = evaluate_crops(core, val_ds, loss_fn, device, batch_size=cfg.batch_size,
                                              pnp=cfg.val_pnp, seed=cfg.seed, amp=use_amp)
                    rec = {"kind": "val", "step": step, **last_val}
                    val_history.append(rec)
                    logger.write(rec)
                    key = [float(last_val["score"]), float(last_val["coord_5"]), -float(last_val.get("loss", 0.0))]
                    if best_key is None or key > best_key:  # ties on the score go to coordinates, then loss
                        best_key, best_score = key, key[0]
                        levels, _ = select_decode_levels(core, val_ds, device, cfg.batch_size)
                        checkpoint(best_path, last_val, gather=False, decode_levels=levels)
                if ctx.enabled:
                    dist.barrier()
            if step % cfg.checkpoint_interval == 0 and step < cfg.iterations:
                checkpoint(last_path, last_val)
    finally:
        if bar is not None:
            bar.close()
    decode_levels = None
    if ctx.main:  # on held-out crops when there are some, else on training crops without DZI / augmentation
        chooser = val_ds or CropDataset(train_ds.instances, mesh, info, crop_settings(cfg, net_cfg, False), cfg.seed)
        decode_levels, accuracy = select_decode_levels(core, chooser, device, cfg.batch_size)
        logger.write({"kind": "decode_levels", "step": step, "decode_levels": decode_levels,
                      "coord_5_by_levels": accuracy})
    checkpoint(last_path, last_val, decode_levels=decode_levels)
    logger.close()
    del it
    if ctx.main:
        log.info("training %s after %d steps (%s)", status, step, last_path)
    return TrainResult(run_dir=run_dir, steps=step, status=status, last_checkpoint=last_path,
                       best_checkpoint=best_path if best_path.is_file() else None, best_score=best_score,
                       final_loss=final_loss, seconds=time.monotonic() - t_start, history=history,
                       val_history=val_history, skipped_steps=skipped, model=core)
