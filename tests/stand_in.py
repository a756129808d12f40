"""A stand-in network for tests: fixed logits (e.g. a crop's exact GT codes), whatever the input image."""

from __future__ import annotations

import torch


class FixedLogits(torch.nn.Module):
    """Returns ``logits`` [1, 1 + 2C, h, w] expanded to the batch size of the input."""

    def __init__(self, logits: torch.Tensor):
        super().__init__()
        self.register_buffer("logits", logits)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.logits.expand(x.shape[0], -1, -1, -1)
