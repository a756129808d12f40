"""Validation of a network on crops: mask IoU, bit accuracy, coordinate accuracy, ADD(-S) through PnP, and the
choice of how many code levels to decode. Network outputs go through the one decoder,
:func:`hccepose.model.decode.decode_output`."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from hccepose.core import codec
from hccepose.core.geometry import CropBox, crop_pixel_grid
from hccepose.core.model_info import ModelInfo
from hccepose.data import CropDataset
from hccepose.mesh import Mesh
from hccepose.model import HierarchicalLoss
from hccepose.model.decode import DecodedOutput, decode_codes, decode_output, output_probabilities
from hccepose.train.precision import autocast_context

log = logging.getLogger(__name__)

THRESHOLDS_PERCENT = (2, 5, 10)


def _symmetric_points(mesh: Mesh, n: int = 1000) -> np.ndarray:
    """Up to n mesh vertices, evenly spread over the vertex list (the ADD(-S) model points)."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if len(v) <= n:
        return v
    return v[np.linspace(0, len(v) - 1, n).round().astype(int)]


def _gt_xyz(batch: dict, info: ModelInfo) -> np.ndarray:
    """The batch's rendered front/back coordinates in mm, [B, 2, h, w, 3] float64."""
    return codec.denormalise(torch.stack([batch["front_xyz"], batch["back_xyz"]], 1)
                             .permute(0, 1, 3, 4, 2).double().numpy(), info)


def _add(sums: dict[str, float], key: str, value: float) -> None:
    sums[key] = sums.get(key, 0.0) + value


class _PoseCheck:
    """ADD(-S) < 0.1 d of the PnP pose of one crop (``enabled`` False when the PnP package cannot load)."""

    def __init__(self, dataset: CropDataset, seed: int, enabled: bool) -> None:
        self.solve: Callable[..., Any] | None = None
        if enabled:
            try:
                from hccepose.evaluate.pose_errors import add, adi
                from hccepose.pnp.solver import solve_pose

                self.solve, self.error = solve_pose, (adi if dataset.info.is_symmetric else add)
            except ImportError as e:  # pnp not available: the other metrics still run
                log.warning("validation without ADD(-S): %s", e)
        self.points = _symmetric_points(dataset.mesh)
        self.rng = np.random.default_rng([seed, 1])
        self.diameter, self.output_size = dataset.info.diameter, dataset.settings.output_size

    def __call__(self, mask: np.ndarray, front: np.ndarray, back: np.ndarray, meta: dict, b: int) -> float:
        crop = CropBox(*(float(v) for v in meta["crop"][b]))
        grid = crop_pixel_grid(crop, self.output_size)
        if mask.sum() < 6:
            return 0.0
        res = self.solve(mask, front, back, grid, meta["K"][b].numpy(), rng=self.rng)
        if not res.success:
            return 0.0
        e = self.error(res.R, res.t, meta["R"][b].numpy(), meta["t"][b].numpy(), self.points)
        return float(e < 0.1 * self.diameter)


def _instance_metrics(sums: dict[str, float], dec: DecodedOutput, b: int, vis: np.ndarray, sil: np.ndarray,
                      bits_ok: np.ndarray, xyz_gt: np.ndarray, diameter: float) -> None:
    """Add crop b's mask IoU, bit accuracy and front/back coordinate accuracies to ``sums``."""
    pred = dec.mask[b]
    inter = np.count_nonzero(pred & vis[b])
    union = np.count_nonzero(pred | vis[b])
    _add(sums, "mask_iou", inter / union if union else 1.0)
    if sil[b].any():
        _add(sums, "bit_acc", float(bits_ok[b][:, sil[b]].mean()))
    both = pred & sil[b]
    for k, (surface, xyz) in enumerate((("front", dec.front_xyz), ("back", dec.back_xyz))):
        err = np.linalg.norm(xyz[b][both] - xyz_gt[b, k][both], axis=-1)
        for p in THRESHOLDS_PERCENT:
            _add(sums, f"coord_{surface}_{p}", float(np.mean(err < p / 100.0 * diameter)) if err.size else 0.0)


def _final_metrics(sums: dict[str, float], n_inst: int) -> dict[str, float]:
    """Means over the instances, plus ``coord_5`` (front/back mean) and ``score`` (ADD(-S), else coord_5)."""
    metrics = {k: float(v) / max(n_inst, 1) for k, v in sums.items()}
    metrics["instances"] = float(n_inst)
    metrics["coord_5"] = 0.5 * (metrics.get("coord_front_5", 0.0) + metrics.get("coord_back_5", 0.0))
    metrics["score"] = metrics["add_s"] if "add_s" in metrics else metrics["coord_5"]
    return metrics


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
    pose_check = _PoseCheck(dataset, seed, pnp)
    sums: dict[str, float] = {}
    n_inst = 0
    for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0):
        image = batch["image"].to(device)
        with autocast_context(device, amp):
            out = model(image)
        out = out.float()
        gt_mask = batch["mask"].to(device)
        if loss_fn is not None:
            loss, _ = loss_fn(out, gt_mask, batch["front_codes"].to(device), batch["back_codes"].to(device))
            _add(sums, "loss", float(loss) * len(image))
        dec = decode_output(out, s.scheme, s.levels, info, bits=True)
        gt_codes = torch.stack([batch["front_codes"], batch["back_codes"]], 1).permute(0, 1, 3, 4, 2).numpy()
        bits_ok = dec.bits == codec.code_bits(gt_codes, s.scheme, s.levels)
        sil = batch["label_mask"].numpy() > 0.5
        vis = gt_mask.cpu().numpy() > 0.5
        xyz_gt = _gt_xyz(batch, info)
        for b in range(len(image)):
            _instance_metrics(sums, dec, b, vis, sil, bits_ok, xyz_gt, info.diameter)
            if pose_check.solve is not None:
                _add(sums, "add_s", pose_check(dec.mask[b], dec.front_xyz[b], dec.back_xyz[b], batch["meta"], b))
            n_inst += 1
    model.train(was_training)
    if loss_fn is not None:
        loss_fn.train(was_training)
    return _final_metrics(sums, n_inst)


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
    counts = 1 if s.scheme == "cce" else s.levels
    pick = np.unique(np.linspace(0, len(dataset) - 1, min(max_instances, len(dataset))).round().astype(int))
    hits, total = np.zeros(counts), 0
    for start in range(0, len(pick), batch_size):
        batch = torch.utils.data.default_collate([dataset[int(i)] for i in pick[start:start + batch_size]])
        _, codes = output_probabilities(model(batch["image"].to(device)), codec.code_channels(s.scheme, s.levels))
        sil = batch["label_mask"].numpy() > 0.5  # [B, h, w]
        gt = _gt_xyz(batch, info)  # [B, 2, h, w, 3]
        both = np.stack([sil, sil], 1)
        total += int(both.sum())
        for k in range(counts):
            xyz = decode_codes(codes, s.scheme, s.levels, info, decode_levels=k + 1)
            err = np.linalg.norm(xyz[both] - gt[both], axis=-1)
            hits[k] += np.count_nonzero(err < threshold_percent / 100.0 * info.diameter)
    model.train(was_training)
    accuracy = (hits / max(total, 1)).tolist()
    best = max(range(counts), key=lambda k: (accuracy[k], k))
    return best + 1, accuracy
