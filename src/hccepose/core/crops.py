"""Resampling images and masks into a square crop, and a crop-resolution mask back to the image.

The crop <-> image mapping is :func:`hccepose.core.geometry.crop_affine` (written once there); this module
only resamples with OpenCV. The window itself is :func:`hccepose.core.geometry.square_crop` at inference
time; training jitters it on top (:func:`hccepose.data.crops.dzi_crop`).
"""

from __future__ import annotations

import cv2
import numpy as np

from hccepose.core.geometry import CropBox, crop_affine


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


def crop_mask_to_image(crop_mask: np.ndarray, crop: CropBox, image_shape: tuple[int, int]) -> np.ndarray:
    """Warp a crop-resolution mask back to image pixels (nearest), with the inverse of the crop mapping."""
    h, w = image_shape
    A = crop_affine(crop, crop_mask.shape[0])
    warped = cv2.warpAffine(crop_mask.astype(np.uint8), A[:2], (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return warped > 0
