"""Box targets of the detector (encoding), its loss, and the decoding of its output into boxes.

Encoding (TTFNet-style): each box puts an elliptical Gaussian on the heatmap of its class, peak 1 at the cell
holding its centre, sigma = ``alpha`` x (box side) / 6 per axis; the cells inside the box and within that
ellipse regress the box (their weights follow the Gaussian and sum to 1 per box; a smaller box wins where two
overlap). The loss is the penalty-reduced focal loss of CenterNet on the heatmap plus ``box_weight`` x the
GIoU loss of the boxes the regressing cells predict. Decoding keeps the 3x3 local maxima of the heatmap and
reads each one's box from the four distances of the cells around it, weighted by their score squared (chosen
on the demo's val splits). All coordinates are pixel edges of the network input (:mod:`hccepose.detect.network`);
boxes are (x1, y1, x2, y2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

#: sigma of the Gaussians as a fraction of the box side / 6 (TTFNet's alpha = beta = 0.54)
ALPHA = 0.54


@dataclass
class BoxTargets:
    """The targets of one image: heat [K, h, w] in [0, 1], boxes [4, h, w] (x1, y1, x2, y2) and weights
    [h, w] (0 where a cell regresses no box)."""

    heat: np.ndarray
    boxes: np.ndarray
    weight: np.ndarray


def cell_centres(h: int, w: int, stride: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """[2, h, w]: the (x, y) input-pixel coordinate of each cell centre of a stride-``stride`` map."""
    ys, xs = torch.meshgrid(torch.arange(h, device=device), torch.arange(w, device=device), indexing="ij")
    return (torch.stack([xs, ys]).float() + 0.5) * stride


def distances_to_boxes(dist: torch.Tensor, stride: int) -> torch.Tensor:
    """[B, 4, h, w] distances (left, top, right, bottom) -> [B, 4, h, w] boxes (x1, y1, x2, y2)."""
    c = cell_centres(dist.shape[-2], dist.shape[-1], stride, dist.device).to(dist.dtype)
    return torch.cat([c - dist[:, :2], c + dist[:, 2:]], dim=1)


def encode_targets(boxes: np.ndarray, classes: np.ndarray, num_classes: int, out_hw: tuple[int, int],
                   stride: int, alpha: float = ALPHA) -> BoxTargets:
    """Targets of one image for ``boxes`` [N, 4] (x1, y1, x2, y2, input pixels) of ``classes`` [N] (0-based)
    on a map of ``out_hw`` cells. Boxes whose centre falls outside the map or that are empty are skipped."""
    h, w = out_hw
    heat = np.zeros((num_classes, h, w), np.float32)
    target = np.zeros((4, h, w), np.float32)
    weight = np.zeros((h, w), np.float32)
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    classes = np.asarray(classes, np.int64).reshape(-1)
    grid = np.stack(np.meshgrid(np.arange(w), np.arange(h), indexing="xy"))  # [2, h, w] cell (x, y) indices
    centres = (grid + 0.5) * stride
    areas = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1)
    for i in np.argsort(-areas):  # large boxes first: a smaller box overwrites the cells they share
        lo, hi = boxes[i, :2], boxes[i, 2:]
        if np.any(hi <= lo):
            continue
        peak = np.floor((lo + hi) / 2 / stride).astype(int)
        if np.any(peak < 0) or peak[0] >= w or peak[1] >= h:
            continue
        sigma = np.maximum(alpha * (hi - lo) / stride / 6.0, 0.25)[:, None, None]
        g = np.exp(-0.5 * np.sum(((grid - peak[:, None, None]) / sigma) ** 2, axis=0))
        np.maximum(heat[classes[i]], g, out=heat[classes[i]])
        inside = np.all((centres > lo[:, None, None]) & (centres < hi[:, None, None]), axis=0)
        region = inside & (g > np.exp(-4.5))  # within 3 sigma
        region[peak[1], peak[0]] = True
        target[:, region] = boxes[i][:, None]
        weight[region] = g[region] / g[region].sum()
    return BoxTargets(heat, target, weight)


def focal_loss(logits: torch.Tensor, heat: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss (alpha 2, beta 4), summed and divided by the number of peaks."""
    p = torch.sigmoid(logits.float()).clamp(1e-4, 1 - 1e-4)
    pos = heat >= 1.0 - 1e-6
    pos_loss = -(torch.log(p) * (1 - p) ** 2)[pos].sum()
    neg_loss = -(torch.log(1 - p) * p ** 2 * (1 - heat) ** 4)[~pos].sum()
    return (pos_loss + neg_loss) / pos.sum().clamp(min=1)


def detection_loss(heat_logits: torch.Tensor, dist: torch.Tensor, heat: torch.Tensor, boxes: torch.Tensor,
                   weight: torch.Tensor, stride: int, box_weight: float = 5.0) -> dict[str, torch.Tensor]:
    """{"loss", "heat_loss", "box_loss"} of a batch: outputs [B, K, h, w] / [B, 4, h, w], targets of
    :func:`encode_targets` stacked ([B, K, h, w], [B, 4, h, w], [B, h, w])."""
    from torchvision.ops import generalized_box_iou_loss  # here: decoding (inference) needs no torchvision

    heat_loss = focal_loss(heat_logits, heat)
    sel = weight > 0
    if sel.any():
        pred = distances_to_boxes(dist.float(), stride).permute(0, 2, 3, 1)[sel]
        giou = generalized_box_iou_loss(pred, boxes.permute(0, 2, 3, 1)[sel], reduction="none")
        box_loss = (giou * weight[sel]).sum() / weight[sel].sum()
    else:
        box_loss = dist.sum() * 0.0
    return {"loss": heat_loss + box_weight * box_loss, "heat_loss": heat_loss, "box_loss": box_loss}


def vote_boxes(probs: torch.Tensor, boxes: torch.Tensor, window: int = 3, power: float = 2.0) -> torch.Tensor:
    """[B, K, 4, h, w]: at every cell and class, the mean of the boxes ``boxes`` [B, 4, h, w] that the cells of
    the ``window`` x ``window`` neighbourhood predict, weighted by their class probability ``probs`` [B, K, h, w]
    to the ``power`` (cells off the map weigh nothing). A peak's neighbours see the same object, so their mean
    box is steadier than the peak cell's own."""
    b, k, h, w = probs.shape
    weight = probs ** power
    num = F.avg_pool2d((weight[:, :, None] * boxes[:, None]).reshape(b, k * 4, h, w), window, 1, window // 2)
    den = F.avg_pool2d(weight, window, 1, window // 2)
    return num.reshape(b, k, 4, h, w) / den[:, :, None].clamp_min(1e-12)


def decode_boxes(heat_logits: torch.Tensor, dist: torch.Tensor, stride: int, top_k: int = 100,
                 min_score: float = 0.0, vote_window: int = 3) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per image: (boxes [n, 4] x1 y1 x2 y2, scores [n], class indices [n]) of the heatmap's 3x3 local maxima
    with a score >= ``min_score``, at most ``top_k``, best first. Each box is the :func:`vote_boxes` mean over
    the peak's ``vote_window`` neighbourhood (1: the peak cell's own box; an odd number)."""
    if vote_window < 1 or vote_window % 2 == 0:
        raise ValueError(f"vote_window must be an odd number >= 1, got {vote_window}")
    p = torch.sigmoid(heat_logits.float())
    peaks = p * (F.max_pool2d(p, 3, stride=1, padding=1) == p)
    b, k, h, w = p.shape
    scores, idx = peaks.flatten(1).topk(min(top_k, k * h * w), dim=1)
    boxes = distances_to_boxes(dist.float(), stride)  # [B, 4, h, w]
    if vote_window > 1:
        per_class = vote_boxes(p, boxes, vote_window).permute(0, 2, 1, 3, 4).flatten(2)  # [B, 4, K*h*w]
    else:
        per_class = boxes.flatten(2).repeat(1, 1, k)
    out = []
    for i in range(b):
        keep = scores[i] >= min_score
        s, j = scores[i][keep], idx[i][keep]
        out.append((per_class[i][:, j].T.cpu().numpy().astype(np.float64), s.cpu().numpy().astype(np.float64),
                    (j // (h * w)).cpu().numpy()))
    return out
