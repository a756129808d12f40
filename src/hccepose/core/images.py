"""Network input images: uint8 RGB -> ImageNet-normalised float32 (what every network of the project takes).

The one place the normalisation is written: the training crops (:mod:`hccepose.data`), the Estimator
(:mod:`hccepose.inference`) and the networks' docs (:mod:`hccepose.model`) all use :func:`normalise_images`.
"""

from __future__ import annotations

import torch

#: ImageNet channel statistics (RGB order) of torchvision's pretrained weights, for images scaled to [0, 1].
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def normalise_images(images: torch.Tensor, channels_last: bool = False) -> torch.Tensor:
    """uint8 RGB images [B, 3, H, W] (or [B, H, W, 3] with ``channels_last``) -> float32 [B, 3, H, W].

    Scales to [0, 1] and applies :data:`IMAGENET_MEAN` / :data:`IMAGENET_STD`; a single image (3 dims) works too.
    """
    if not isinstance(images, torch.Tensor) or images.dtype != torch.uint8:
        raise TypeError(f"images must be a uint8 torch tensor, got {type(images).__name__} "
                        f"{getattr(images, 'dtype', '')}")
    if channels_last:
        images = images.movedim(-1, -3)
    if images.dim() not in (3, 4) or images.shape[-3] != 3:
        layout = "[B, H, W, 3]" if channels_last else "[B, 3, H, W]"
        raise ValueError(f"images must have shape {layout}, got {tuple(images.shape)}")
    mean = torch.tensor(IMAGENET_MEAN, device=images.device).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=images.device).view(3, 1, 1)
    return (images.float() / 255.0 - mean) / std
