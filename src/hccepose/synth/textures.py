"""Random images for backgrounds and surface textures: procedural (noise, gradients, checker, stripes) or
crops of images from a folder. Every function takes a numpy Generator; the same state gives the same image."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hccepose.core.errors import ConfigError, MissingPathError

PROCEDURAL_KINDS = ("noise", "gradient", "checker", "stripes")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def random_colour(rng: np.random.Generator, n: int = 1) -> np.ndarray:
    """``n`` random RGB colours as float32 in [0, 1], shape (n, 3); varied in hue and brightness."""
    hsv = np.stack([rng.uniform(0, 180, n), rng.uniform(0, 255, n), rng.uniform(40, 255, n)], axis=-1)
    rgb = cv2.cvtColor(hsv.astype(np.float32).reshape(n, 1, 3) * np.array([2, 1 / 255, 1 / 255], np.float32),
                       cv2.COLOR_HSV2RGB)
    return rgb.reshape(n, 3)


def _coords(height: int, width: int, angle: float) -> np.ndarray:
    """Pixel coordinates projected on a direction of ``angle`` radians (one value per pixel, (H, W))."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    return x * np.float32(np.cos(angle)) + y * np.float32(np.sin(angle))


def fractal_noise(rng: np.random.Generator, height: int, width: int, octaves: int | None = None) -> np.ndarray:
    """Smooth multi-octave value noise in [0, 1], shape (H, W, 3) float32 (one field per channel)."""
    octaves = int(rng.integers(2, 6)) if octaves is None else octaves
    base = int(rng.integers(2, 9))
    out = np.zeros((height, width, 3), np.float32)
    total = 0.0
    for o in range(octaves):
        cells = base * 2**o
        grid = rng.random((cells + 1, cells + 1, 3), dtype=np.float32)
        amp = 0.55**o
        out += amp * cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
        total += amp
    return np.clip(out / total, 0.0, 1.0)


def procedural_texture(rng: np.random.Generator, height: int, width: int, kind: str | None = None) -> np.ndarray:
    """One random procedural image (H, W, 3) uint8 RGB of ``kind`` (one of PROCEDURAL_KINDS; random if None),
    mixed with a little noise so that no surface is perfectly flat in colour."""
    kind = PROCEDURAL_KINDS[int(rng.integers(len(PROCEDURAL_KINDS)))] if kind is None else kind
    if kind not in PROCEDURAL_KINDS:
        raise ValueError(f"texture kind {kind!r} is not one of {PROCEDURAL_KINDS}")
    c0, c1 = random_colour(rng, 2)
    scale = max(height, width)
    if kind == "noise":
        n = fractal_noise(rng, height, width)
        w = n.mean(axis=-1, keepdims=True) if rng.random() < 0.6 else n
        img = c0 * (1 - w) + c1 * w
    elif kind == "gradient":
        s = _coords(height, width, rng.uniform(0, 2 * np.pi))
        s = (s - s.min()) / max(float(np.ptp(s)), 1e-6)
        img = c0 * (1 - s[..., None]) + c1 * s[..., None]
    elif kind == "checker":
        cell = rng.uniform(0.03, 0.25) * scale
        a = rng.uniform(0, np.pi / 2)
        u, v = _coords(height, width, a), _coords(height, width, a + np.pi / 2)
        sel = ((np.floor(u / cell) + np.floor(v / cell)) % 2).astype(np.float32)[..., None]
        img = c0 * (1 - sel) + c1 * sel
    else:  # stripes
        period = rng.uniform(0.02, 0.2) * scale
        duty = rng.uniform(0.3, 0.7)
        s = _coords(height, width, rng.uniform(0, np.pi))
        sel = ((s / period) % 1.0 < duty).astype(np.float32)[..., None]
        img = c0 * (1 - sel) + c1 * sel
    grain = fractal_noise(rng, height, width, octaves=3).mean(axis=-1, keepdims=True) - 0.5
    img = img * (1.0 + rng.uniform(0.0, 0.5) * grain)
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def list_images(folder: str | Path) -> list[Path]:
    """Image files of a folder (recursive), sorted so that the choice from a seed is reproducible (the folder is
    ``SynthConfig.textures_dir``: a missing or empty one is a ConfigError naming that field)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MissingPathError(f"not a folder: {folder}", field="textures_dir")
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not files:
        raise ConfigError(f"{folder} holds no images ({', '.join(IMAGE_SUFFIXES)})", field="textures_dir")
    return files


def image_crop(rng: np.random.Generator, path: Path, height: int, width: int) -> np.ndarray:
    """A random crop of the image at ``path`` with the aspect of (H, W), resized to it; RGB uint8."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"texture image {path}: cannot be read")
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    ih, iw = img.shape[:2]
    frac = rng.uniform(0.4, 1.0)
    ch = min(ih, int(round(iw * height / width))) * frac
    cw = ch * width / height
    ch, cw = max(1, int(ch)), max(1, min(iw, int(cw)))
    y0 = int(rng.integers(0, ih - ch + 1))
    x0 = int(rng.integers(0, iw - cw + 1))
    crop = img[y0 : y0 + ch, x0 : x0 + cw]
    return cv2.resize(crop, (width, height), interpolation=cv2.INTER_AREA if cw > width else cv2.INTER_LINEAR)


class TextureSource:
    """Draws random images: procedural ones, or (with probability ``image_prob``) crops of the images of
    ``folder`` when one is given."""

    def __init__(self, folder: str | Path | None = None, image_prob: float = 0.7) -> None:
        self.files = list_images(folder) if folder is not None else []
        self.image_prob = image_prob

    def sample(self, rng: np.random.Generator, height: int, width: int, max_side: int = 320) -> np.ndarray:
        """One random image (H, W, 3) uint8 RGB. Procedural images larger than ``max_side`` are drawn at
        that size and upscaled (bilinear), which is 4x faster at 640x480 and only softens them a little."""
        if self.files and rng.random() < self.image_prob:
            return image_crop(rng, self.files[int(rng.integers(len(self.files)))], height, width)
        s = min(1.0, max_side / max(height, width))
        if s == 1.0:
            return procedural_texture(rng, height, width)
        small = procedural_texture(rng, max(1, round(height * s)), max(1, round(width * s)))
        return cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)
