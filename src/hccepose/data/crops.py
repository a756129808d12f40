"""Training crops: the square 1.5x box with dynamic zoom-in (DZI) jitter, and warping images and masks into it.

The crop <-> image mapping is :func:`hccepose.core.geometry.crop_affine` (written once there); this module only
chooses the :class:`~hccepose.core.geometry.CropBox` and resamples with OpenCV.

DZI (after GDR-Net): the box centre moves by ``U(-shift, shift) * (w, h)`` and its size is scaled by
``U(scale_lo, scale_hi)`` before the square ``crop_scale * max(w, h)`` window is taken.
"""

from __future__ import annotations

import cv2
import numpy as np

from hccepose.core.geometry import CropBox, box_centre, crop_affine, square_crop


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


def warp_image(image: np.ndarray, crop: CropBox, out_size: int, nearest: bool = False) -> np.ndarray:
    """Resample an image (H, W[, C]) into the out_size x out_size crop (bilinear, or nearest for labels);
    pixels outside the image are 0."""
    A = crop_affine(crop, out_size)[:2]
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpAffine(image, A, (out_size, out_size), flags=flags, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=0)


def warp_mask(mask: np.ndarray, crop: CropBox, out_size: int) -> np.ndarray:
    """A bool mask resampled into the crop with nearest-neighbour sampling."""
    return warp_image(np.ascontiguousarray(mask, dtype=np.uint8), crop, out_size, nearest=True) > 0
