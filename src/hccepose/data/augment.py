"""GDR-Net-style colour / blur / noise augmentation of RGB crops, through albumentations.

Each op has its own probability (REFERENCE_FACTS.md, "GDR-Net-style augmentation"); the whole chain runs
with probability ``p`` (0.8). Geometry is untouched, so labels need no change. Every call is seeded
(:func:`augment`), so a sample depends only on its seed, not on which worker made it.

The blur sizes are pixels of the paper's 256-px crop; for another crop size they scale with it
(``input_size / 256``), so that a blur covers the same share of the object: sigma 3 px of a 256-px crop
is 0.75 px of a 64-px crop (unscaled, it would smear a 64-px crop as a 12-px sigma smears a 256-px one).
The motion-blur kernel keeps OpenCV's smallest size, 3.

Op                 probability  setting (at 256 px)
salt and pepper    0.3          amount 1-5 % of pixels
motion blur        0.2          kernel 3-7 (odd; scaled, at least 3)
coarse dropout     0.4          4-32 holes of 2-8 % of the side (filled with 0)
gaussian blur      0.5          sigma 0.1-3 px (scaled)
add                0.5          -20..20 (all channels)
invert             0.4          whole image
multiply           0.5 (x2)     0.7..1.4, once per channel and once for the whole image
contrast           0.5          factor 0.5..2.0
"""

from __future__ import annotations

import albumentations as A
import numpy as np

#: the crop size the blur settings are given for (the paper's network input)
REFERENCE_INPUT_SIZE = 256


def blur_settings(input_size: int) -> tuple[tuple[int, int], tuple[float, float]]:
    """(motion-blur kernel range, gaussian sigma range in px) for crops of ``input_size`` px."""
    if isinstance(input_size, bool) or int(input_size) != input_size or input_size <= 0:
        raise ValueError(f"input_size must be a positive integer, got {input_size!r}")
    scale = input_size / REFERENCE_INPUT_SIZE

    def odd_kernel(k: float) -> int:
        return max(3, 2 * int(round((k * scale - 1) / 2)) + 1)

    return (odd_kernel(3), odd_kernel(7)), (0.1 * scale, 3.0 * scale)


def build_augmentation(p: float = 0.8, input_size: int = REFERENCE_INPUT_SIZE) -> A.Compose:
    """The augmentation chain for ``input_size``-px crops (uint8 RGB in, uint8 RGB out)."""
    motion_kernel, blur_sigma = blur_settings(input_size)
    ops = [
        A.SaltAndPepper(amount=(0.01, 0.05), p=0.3),
        A.MotionBlur(blur_limit=motion_kernel, p=0.2),
        A.CoarseDropout(num_holes_range=(4, 32), hole_height_range=(0.02, 0.08), hole_width_range=(0.02, 0.08),
                        fill=0, p=0.4),
        A.GaussianBlur(blur_limit=0, sigma_limit=blur_sigma, p=0.5),
        A.RandomBrightnessContrast(brightness_limit=(-20 / 255, 20 / 255), contrast_limit=(0.0, 0.0),
                                   brightness_by_max=True, p=0.5),
        A.InvertImg(p=0.4),
        A.MultiplicativeNoise(multiplier=(0.7, 1.4), per_channel=True, elementwise=False, p=0.5),
        A.MultiplicativeNoise(multiplier=(0.7, 1.4), per_channel=False, elementwise=False, p=0.5),
        A.RandomBrightnessContrast(brightness_limit=(0.0, 0.0), contrast_limit=(-0.5, 1.0), p=0.5),
    ]
    return A.Compose(ops, p=p, seed=0)


def augment(chain: A.Compose, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Apply ``chain`` to a uint8 RGB image with randomness drawn from ``rng`` (deterministic per rng state).

    Whether the chain runs at all (its ``p``) is drawn from ``rng`` too; then each op gets its own seed
    (:func:`seed_ops`) and the chain is applied with ``force_apply``. ``Compose.set_random_seed`` is not used:
    it gives every op the same seed, which makes the ops' "apply?" draws identical (all ops fire together or
    none does: albumentations 2.0.8), and re-seeding every op per sample is a fifth of a sample's cost.
    """
    image = np.ascontiguousarray(image)
    if rng.random() >= chain.p:
        return image
    seed_ops(chain, rng)
    out = chain(image=image, force_apply=True)["image"]
    return np.ascontiguousarray(out, dtype=np.uint8)


def seed_ops(chain: A.Compose, rng: np.random.Generator) -> None:
    """Seed each op of the chain from ``rng`` (distinct seeds, see :func:`augment`)."""
    seeds = rng.integers(0, 2**31 - 1, size=len(chain.transforms))
    for op, seed in zip(chain.transforms, seeds):
        op.set_random_seed(int(seed))
