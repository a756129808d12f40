"""Training crops: the square 1.5x box with dynamic zoom-in (DZI) jitter.

Only the choice of the :class:`~hccepose.core.geometry.CropBox` lives here; resampling into it is
:mod:`hccepose.core.crops` (``warp_image`` / ``warp_mask``, re-exported), which inference uses too.

DZI (after GDR-Net): the box centre moves by ``U(-shift, shift) * (w, h)`` and its size is scaled by
``U(scale_lo, scale_hi)`` before the square ``crop_scale * max(w, h)`` window is taken.
"""

from __future__ import annotations

import numpy as np

from hccepose.core.crops import warp_image, warp_mask
from hccepose.core.geometry import CropBox, box_centre, square_crop

__all__ = ["dzi_crop", "warp_image", "warp_mask"]


def dzi_crop(box_xywh, rng: np.random.Generator | None, crop_scale: float = 1.5, shift: float = 0.25,
             scale_range: tuple[float, float] = (0.75, 1.25)) -> CropBox:
    """The square training crop around a BOP box [x, y, w, h]; ``rng=None`` gives the un-jittered
    :func:`~hccepose.core.geometry.square_crop`."""
    if rng is None:
        return square_crop(box_xywh, scale=crop_scale)
    box = square_crop(box_xywh, scale=crop_scale)  # validates the box
    _, _, w, h = (float(v) for v in box_xywh)
    cx, cy = box_centre(box_xywh)
    dx, dy = rng.uniform(-shift, shift, size=2)
    s = rng.uniform(scale_range[0], scale_range[1])
    return CropBox(cx + dx * w, cy + dy * h, box.side * s)
