"""What an int8 network is calibrated on (``hccepose export --int8 static``): for a pose network the Estimator's
input crops (``core.geometry.square_crop`` of the GT boxes, ``core.crops.warp_image``) of a split's images, for the
detector the images themselves. Calibrate on a
training or validation split, never on the split that the quantised network is scored on."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hccepose.bop import BopDataset
from hccepose.core.crops import warp_image
from hccepose.core.geometry import square_crop
from hccepose.detect.boxes import GTBoxes


def calibration_crops(dataset: str | Path, split: str, obj_id: int, input_size: int, crop_scale: float = 1.5,
                      count: int = 64, seed: int = 0) -> np.ndarray:
    """Up to ``count`` uint8 crops [N, S, S, 3] of object ``obj_id``'s GT boxes (``bbox_visib``, the oracle's) on
    the split's images, taken in a seeded random order of images. ValueError naming the split when it holds no box
    of the object."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    bop_split = BopDataset(dataset).split(split)
    gt = GTBoxes(bop_split, [obj_id])
    keys = [(sid, im) for sid in bop_split.scene_ids for im in bop_split.scene(sid).image_ids]
    crops: list[np.ndarray] = []
    for k in np.random.default_rng(seed).permutation(len(keys)):
        sid, im = keys[k]
        boxes = gt.detections(sid, im)
        if not boxes:
            continue
        image = bop_split.scene(sid).read_rgb(im)
        for box in boxes[:count - len(crops)]:
            crops.append(warp_image(image, square_crop(box.bbox, scale=crop_scale), input_size))
        if len(crops) == count:
            break
    if not crops:
        raise ValueError(f"{dataset}: split {split!r} has no GT box of object {obj_id} to calibrate on")
    return np.stack(crops)


def calibration_images(dataset: str | Path, split: str, count: int = 64, seed: int = 0) -> list[np.ndarray]:
    """Up to ``count`` of the split's images (uint8 RGB), in a seeded random order: a detector's calibration
    inputs. ValueError naming the split when it has no image."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    bop_split = BopDataset(dataset).split(split)
    keys = [(sid, im) for sid in bop_split.scene_ids for im in bop_split.scene(sid).image_ids]
    if not keys:
        raise ValueError(f"{dataset}: split {split!r} has no image to calibrate on")
    order = np.random.default_rng(seed).permutation(len(keys))[:count]
    return [bop_split.scene(keys[k][0]).read_rgb(keys[k][1]) for k in order]
