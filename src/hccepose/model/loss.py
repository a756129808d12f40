"""The hierarchical loss of HccePose (paper Sec. 3.3) with error-histogram level weights.

``L = L_M + gamma (L_front + L_back)``:

- ``L_M``: mean over all pixels of ``|m_gt - sigmoid(mask logit)|`` (L1, GT visible mask).
- ``L_front`` / ``L_back``: on the code pixels P (the predicted mask ``sigmoid(mask logit) >= 0.5``, detached;
  ``code_mask="gt"`` uses the GT mask), per code channel (component k in x/y/z, level i) the mean over P of
  ``|c_gt - sigmoid(code logit)|``, combined as ``mean_{k,i} w[k, i] * l1[k, i]``. Empty P: 0 (no NaN).

Level weights (no gradient). ``r[s, k, i]`` is the fraction of P where the bit ``B_i`` decoded from the
prediction (``codec.code_bits``, i.e. through Eq. 4 for hcce) differs from the GT's; it is smoothed as the
mean over the last ``window`` training iterations (a ring buffer in the module's state_dict, so a resumed
run restores it). ``h_i = exp(sigma * min(r_i, 0.5 - r_i))`` and, per histogram, ``w = L * h / sum(h)``:
the weights of one histogram average to 1, so uniform weights give the plain mean L1 over all channels.

- ``"h3"`` (default): 6 histograms, one per surface and component.
- ``"h1"``: one histogram shared by all six (r averaged over surfaces and components), as ZebraPose.
- ``"h0"``: uniform weights.
- ``cce`` has one level per component, so its weights are always 1 (its bit error rates are still reported).

Levels whose error fell to ~0 (learnt) or that sit at ~0.5 (still noise) get ``h ~ 1``; levels in between
get up to ``exp(sigma / 4)``: the weight moves from coarse to fine levels as training proceeds (Fig. 6).

The buffer is updated only in training mode (``module.train()``); in eval mode the loss reads it unchanged.
"""

from __future__ import annotations

import torch
from torch import nn

from hccepose.core import codec
from hccepose.model.names import CODE_MASKS, WEIGHTINGS

SURFACES = ("front", "back")
COMPONENTS = ("x", "y", "z")


def histogram_weights(rates: torch.Tensor, sigma: float) -> torch.Tensor:
    """Error rates [..., L] -> weights [..., L]: ``L * h / sum(h)``, ``h = exp(sigma * min(r, 0.5 - r))``."""
    h = torch.exp(sigma * torch.minimum(rates, 0.5 - rates))
    return h * (rates.shape[-1] / h.sum(dim=-1, keepdim=True))


class HierarchicalLoss(nn.Module):
    """``forward(output, gt_mask_visib, gt_front_codes, gt_back_codes) -> (loss, stats)``; see the module doc.

    output [B, 1 + 2C, h, w] raw logits; gt_mask_visib [B, h, w] 0/1; gt codes [B, C, h, w] in [0, 1] with
    C = ``codec.code_channels(scheme, levels)``. ``stats`` holds floats: loss, mask_loss, code_loss
    (= L_front + L_back, before gamma), front_loss, back_loss, code_pixels, bit_error (mean over all bits),
    ``err/{front,back}/{x,y,z}/{i}`` (this batch's bit error rate, level i from 1) and
    ``w/{front,back}/{x,y,z}/{i}`` (the weight used). Error rates are NaN when no pixel is a code pixel.
    ``sync_distributed``: under torch.distributed, pool the bit error counts of all ranks (training mode).
    """

    def __init__(self, scheme: str = "hcce", levels: int = 8, gamma: float = 3.0, sigma: float = 3.0,
                 window: int = 100, weighting: str = "h3", code_mask: str = "predicted",
                 sync_distributed: bool = True) -> None:
        super().__init__()
        self.channels = codec.code_channels(scheme, levels)  # validates scheme and levels
        if weighting not in WEIGHTINGS:
            raise ValueError(f"HierarchicalLoss weighting must be one of {WEIGHTINGS}, got {weighting!r}")
        if code_mask not in CODE_MASKS:
            raise ValueError(f"HierarchicalLoss code_mask must be one of {CODE_MASKS}, got {code_mask!r}")
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ValueError(f"HierarchicalLoss window must be a positive integer, got {window!r}")
        self.scheme, self.levels = scheme, int(levels)
        self.gamma, self.sigma = float(gamma), float(sigma)
        self.window, self.weighting, self.code_mask = window, weighting, code_mask
        self.sync_distributed = bool(sync_distributed)
        # Code channels per component (weighting dimension): L for hcce/hbce, 1 for cce.
        self.code_levels = self.channels // 3
        self.register_buffer("history", torch.zeros(window, 2, 3, self.levels))
        self.register_buffer("history_count", torch.zeros((), dtype=torch.long))

    # ------------------------------------------------------------------------------------- histogram state

    def error_rates(self) -> torch.Tensor | None:
        """Smoothed bit error rates [2, 3, levels] (mean over the filled window), None before any update."""
        n = int(self.history_count)
        if n == 0:
            return None
        return self.history[:min(n, self.window)].mean(dim=0)

    @torch.no_grad()
    def update(self, rates: torch.Tensor) -> None:
        """Push one iteration's error rates [2, 3, levels] into the window."""
        slot = int(self.history_count) % self.window
        self.history[slot] = rates.to(self.history)
        self.history_count += 1

    @torch.no_grad()
    def weights(self) -> torch.Tensor:
        """Level weights [2, 3, code_levels] from the current window (ones when uniform or before any update)."""
        ones = torch.ones(2, 3, self.code_levels, device=self.history.device)
        rates = self.error_rates()
        if self.weighting == "h0" or self.scheme == "cce" or rates is None:
            return ones
        if self.weighting == "h1":
            return histogram_weights(rates.mean(dim=(0, 1)), self.sigma).expand(2, 3, -1).clone()
        return histogram_weights(rates, self.sigma)

    # ------------------------------------------------------------------------------------------- forward

    @torch.no_grad()
    def _batch_error_rates(self, pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor | None:
        """Bit error rates [2, 3, levels] of this batch's code pixels (pred, gt [N, 2, C]); None when N = 0.

        In training mode under torch.distributed (world > 1) the counts are summed over all ranks first, so
        every rank holds the same histogram (every rank must then call the loss each step, as DDP does).
        """
        wrong = torch.zeros(2, 3, self.levels, device=pred.device)
        count = torch.zeros((), device=pred.device)
        if pred.shape[0] > 0:
            diff = codec.code_bits(pred, self.scheme, self.levels) != codec.code_bits(gt, self.scheme, self.levels)
            wrong = diff.float().sum(dim=0).view(2, 3, self.levels)
            count = count + pred.shape[0]
        if (self.sync_distributed and self.training and torch.distributed.is_available()
                and torch.distributed.is_initialized() and torch.distributed.get_world_size() > 1):
            packed = torch.cat([wrong.flatten(), count.view(1)])
            torch.distributed.all_reduce(packed)
            wrong, count = packed[:-1].view(2, 3, self.levels), packed[-1]
        if float(count) == 0:
            return None
        return wrong / count

    def forward(self, output: torch.Tensor, gt_mask_visib: torch.Tensor, gt_front_codes: torch.Tensor,
                gt_back_codes: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """-> (scalar loss, stats); see the class doc."""
        c = self.channels
        b, h, w = gt_mask_visib.shape[0], gt_mask_visib.shape[-2], gt_mask_visib.shape[-1]
        if output.dim() != 4 or tuple(output.shape) != (b, 1 + 2 * c, h, w):
            raise ValueError(f"output must have shape [B, {1 + 2 * c}, h, w] = {(b, 1 + 2 * c, h, w)} "
                             f"(scheme {self.scheme!r}, levels {self.levels}), got {tuple(output.shape)}")
        if gt_mask_visib.dim() != 3:
            raise ValueError(f"gt_mask_visib must have shape [B, h, w], got {tuple(gt_mask_visib.shape)}")
        for name, t in (("gt_front_codes", gt_front_codes), ("gt_back_codes", gt_back_codes)):
            if tuple(t.shape) != (b, c, h, w):
                raise ValueError(f"{name} must have shape {(b, c, h, w)}, got {tuple(t.shape)}")

        output = output.float()
        mask_prob = torch.sigmoid(output[:, 0])
        gt_mask = gt_mask_visib.to(mask_prob.dtype)
        mask_loss = (gt_mask - mask_prob).abs().mean()

        pix = (mask_prob.detach() >= 0.5) if self.code_mask == "predicted" else (gt_mask > 0.5)
        n_pix = int(pix.sum())
        # [N, 2, C]: code pixels only, channels last.
        pred = torch.sigmoid(output[:, 1:].permute(0, 2, 3, 1)[pix]).view(-1, 2, c)
        gt = torch.stack([gt_front_codes, gt_back_codes], dim=1).float().permute(0, 3, 4, 1, 2)[pix]

        rates = self._batch_error_rates(pred, gt)
        if rates is not None and self.training:
            self.update(rates)
        if n_pix > 0:
            l1 = (gt - pred).abs().mean(dim=0).view(2, 3, self.code_levels)
        else:
            l1 = output.new_zeros(2, 3, self.code_levels) + 0.0 * output[:, 1:].sum()  # keeps the graph
        if rates is None:
            rates = torch.full((2, 3, self.levels), float("nan"))
        weights = self.weights().to(l1)
        surface_loss = (weights * l1).mean(dim=(1, 2))  # [2]: front, back
        code_loss = surface_loss.sum()
        loss = mask_loss + self.gamma * code_loss

        stats: dict[str, float] = {
            "loss": float(loss.detach()), "mask_loss": float(mask_loss.detach()),
            "code_loss": float(code_loss.detach()), "front_loss": float(surface_loss[0].detach()),
            "back_loss": float(surface_loss[1].detach()), "code_pixels": float(n_pix),
            "bit_error": float(rates.mean()),
        }
        rates_cpu, weights_cpu = rates.cpu(), weights.cpu()
        for s, surface in enumerate(SURFACES):
            for k, comp in enumerate(COMPONENTS):
                for i in range(self.levels):
                    stats[f"err/{surface}/{comp}/{i + 1}"] = float(rates_cpu[s, k, i])
                for i in range(self.code_levels):
                    stats[f"w/{surface}/{comp}/{i + 1}"] = float(weights_cpu[s, k, i])
        return loss, stats
