"""One network for several objects: a shared trunk, ASPP and decoder, conditioned on the object.

:class:`SharedCodeNetwork` maps ``(x [B, 3, S, S], obj_index [B])`` to the same logits as
:class:`~hccepose.model.network.CodeNetwork` (``[B, 1 + 2C, S/2, S/2]``: mask, front codes, back codes), where
``obj_index`` is each crop's position in the network's object list, so crops of different objects go through one
forward pass. Two ways of telling the network the object (``conditioning``):

- ``"heads"``: one 1x1 output head per object on the shared decoder features (the heads are stored stacked,
  ``[N, 1 + 2C, decoder_channels]``, and each crop's head is gathered: one batched product, no loop);
- ``"film"``: one shared head; a learnt per-object scale and shift (FiLM) of the channels after the ASPP and
  after each decoder stage (an embedding of the object id, initialised to the identity).

Each object keeps its own coordinate normalisation (its models_info box), codec decoding and symmetries: those
live outside the network, per object, as for per-object networks. :class:`SharedLoss` is the hierarchical loss
with one set of error histograms (level weights) per object. :class:`ObjectView` presents one object of a
shared network as a plain ``x -> logits`` module (validation, ONNX export).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from hccepose.model.loss import HierarchicalLoss
from hccepose.model.names import CONDITIONINGS, DEFAULT_CONDITIONING
from hccepose.model.network import CodeNetwork, NetworkConfig, load_pretrained

__all__ = ["CONDITIONINGS", "DEFAULT_CONDITIONING", "ObjectView", "SharedCodeNetwork", "SharedLoss",
           "build_shared_network"]

#: the statistics SharedLoss averages over the objects of a batch (weighted by their share of the crops)
WINDOW_STATS = ("loss", "mask_loss", "code_loss", "front_loss", "back_loss", "bit_error")


def check_conditioning(conditioning: str, num_objects: int) -> None:
    """ValueError naming the argument when ``conditioning`` or ``num_objects`` is not usable."""
    if conditioning not in CONDITIONINGS:
        raise ValueError(f"shared network conditioning must be one of {CONDITIONINGS}, got {conditioning!r}")
    if isinstance(num_objects, bool) or not isinstance(num_objects, int) or num_objects < 1:
        raise ValueError(f"shared network: num_objects must be a positive integer, got {num_objects!r}")


class SharedCodeNetwork(CodeNetwork):
    """A CodeNetwork for ``num_objects`` objects (see the module docstring); ``forward(x, obj_index)``."""

    def __init__(self, cfg: NetworkConfig, num_objects: int, conditioning: str = DEFAULT_CONDITIONING) -> None:
        check_conditioning(conditioning, num_objects)
        super().__init__(cfg)
        self.num_objects, self.conditioning = int(num_objects), conditioning
        d = cfg.decoder_channels
        if conditioning == "heads":
            heads = [nn.Conv2d(d, cfg.out_channels, 1) for _ in range(num_objects)]  # torch's default init each
            del self.head
            self.head_weight = nn.Parameter(torch.stack([h.weight.detach()[:, :, 0, 0] for h in heads]))
            self.head_bias = nn.Parameter(torch.stack([h.bias.detach() for h in heads]))
        else:
            self.film_widths = (cfg.aspp_channels, d, d)
            self.film = nn.Embedding(num_objects, 2 * sum(self.film_widths))
            nn.init.zeros_(self.film.weight)  # scale 1 + 0, shift 0: every object starts as the plain network

    def forward(self, x: torch.Tensor, obj_index: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        """x [B, 3, S, S], obj_index [B] (int64, 0 .. num_objects - 1) -> logits [B, 1 + 2C, S/2, S/2]."""
        if obj_index.dim() != 1 or obj_index.shape[0] != x.shape[0] or obj_index.dtype != torch.long:
            raise ValueError(f"obj_index must be an int64 tensor of shape [{x.shape[0]}] (one object per crop), "
                             f"got {obj_index.dtype} {tuple(obj_index.shape)}")
        if not torch.jit.is_tracing() and obj_index.numel() and (int(obj_index.min()) < 0
                                                                  or int(obj_index.max()) >= self.num_objects):
            raise ValueError(f"obj_index must lie in 0 .. {self.num_objects - 1} (the network's objects), got "
                             f"{sorted(set(obj_index.tolist()))}")
        if self.conditioning == "heads":
            y = self.features(x)
            out = torch.einsum("bdhw,bod->bohw", y, self.head_weight[obj_index].to(y.dtype))
            return out + self.head_bias[obj_index].to(y.dtype)[:, :, None, None]
        e = self.film(obj_index)
        film, start = [], 0
        for c in self.film_widths:
            film.append((1.0 + e[:, start:start + c], e[:, start + c:start + 2 * c]))
            start += 2 * c
        return self.head(self.features(x, film))


class ObjectView(nn.Module):
    """Object ``index`` of a shared network as a one-object network: ``forward(x) = shared(x, [index] * B)``.
    It holds the shared module (no copy): its train / eval mode and weights are the shared network's."""

    def __init__(self, shared: SharedCodeNetwork, index: int) -> None:
        super().__init__()
        if not 0 <= int(index) < shared.num_objects:
            raise ValueError(f"ObjectView: index {index} is not one of the network's {shared.num_objects} objects")
        self.shared, self.index = shared, int(index)
        self.cfg = shared.cfg

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.shared(x, torch.full((x.shape[0],), self.index, dtype=torch.long, device=x.device))


def build_shared_network(cfg: NetworkConfig, num_objects: int,
                         conditioning: str = DEFAULT_CONDITIONING) -> SharedCodeNetwork:
    """A shared network for ``num_objects`` objects; loads ``cfg.pretrained`` (a local file) into the trunk."""
    net = SharedCodeNetwork(cfg, num_objects, conditioning)
    if cfg.pretrained is not None:
        load_pretrained(net.trunk, cfg.pretrained)
    return net


class SharedLoss(nn.Module):
    """The hierarchical loss of a shared network: one :class:`HierarchicalLoss` per object (its own error
    histograms and level weights, updated from that object's crops only).

    ``forward(output, gt_mask_visib, gt_front, gt_back, obj_index) -> (loss, stats)``: the loss is
    ``sum_k (n_k / B) * L_k`` over the objects k present (n_k of the B crops), ``L_k`` the object's hierarchical
    loss on its crops, so a batch of one object gives exactly that object's loss. ``stats``: the same weighted
    means of loss / mask_loss / code_loss / front_loss / back_loss / bit_error, code_pixels summed, and
    ``loss/{k}`` per object present. Under torch.distributed (training mode, world > 1) every object's loss runs
    on every rank, even on no crop, so that the ranks pool their error counts object by object."""

    def __init__(self, num_objects: int, scheme: str = "hcce", levels: int = 8, gamma: float = 3.0,
                 sigma: float = 3.0, window: int = 100, weighting: str = "h3", code_mask: str = "predicted") -> None:
        super().__init__()
        check_conditioning(DEFAULT_CONDITIONING, num_objects)
        self.losses = nn.ModuleList([HierarchicalLoss(scheme, levels, gamma, sigma, window, weighting, code_mask)
                                     for _ in range(num_objects)])

    def forward(self, output: torch.Tensor, gt_mask_visib: torch.Tensor, gt_front_codes: torch.Tensor,
                gt_back_codes: torch.Tensor, obj_index: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        b = output.shape[0]
        if obj_index.dim() != 1 or obj_index.shape[0] != b:
            raise ValueError(f"obj_index must have shape [{b}], got {tuple(obj_index.shape)}")
        pooled = (self.training and torch.distributed.is_available() and torch.distributed.is_initialized()
                  and torch.distributed.get_world_size() > 1)
        obj_index = obj_index.to(output.device)
        total: torch.Tensor | None = None
        stats: dict[str, float] = {k: 0.0 for k in WINDOW_STATS}
        stats["code_pixels"] = 0.0
        for k, loss_fn in enumerate(self.losses):
            sel = obj_index == k
            n = int(sel.sum())
            if n == 0 and not pooled:
                continue
            loss_k, stats_k = loss_fn(output[sel], gt_mask_visib[sel], gt_front_codes[sel], gt_back_codes[sel])
            if n == 0:
                continue
            share = n / b
            total = loss_k * share if total is None else total + loss_k * share
            for key in WINDOW_STATS:
                value = stats_k[key]
                stats[key] += share * value if math.isfinite(value) or key == "loss" else 0.0
            stats["code_pixels"] += stats_k["code_pixels"]
            stats[f"loss/{k}"] = stats_k["loss"]
        assert total is not None  # b >= 1: some object is present
        return total, stats

