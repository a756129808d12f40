"""Image files of a BOP scene: RGB/gray, 16-bit depth PNGs, 0/255 masks (readers and writers)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hccepose.bop.errors import BopFormatError
from hccepose.core.io import atomic_write

DEPTH_MAX = 65535


def _imread(path: str | Path, flags: int) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise BopFormatError(f"{path}: image file not found")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise BopFormatError(f"{path}: cannot decode image")
    return img


def _imwrite(path: str | Path, img: np.ndarray, params: list[int] | None = None) -> None:
    path = Path(path)

    def writer(tmp: Path) -> None:
        try:
            ok = cv2.imwrite(str(tmp), img, params or [])
        except cv2.error as e:
            raise BopFormatError(f"{path}: cannot write image ({e})") from None
        if not ok:
            raise BopFormatError(f"{path}: cannot write image (unknown extension '{path.suffix}'?)")

    atomic_write(path, writer)


def read_rgb(path: str | Path) -> np.ndarray:
    """Any colour or gray image -> RGB uint8 (H, W, 3); gray images are replicated to 3 channels."""
    img = _imread(path, cv2.IMREAD_COLOR)  # always 8-bit, 3 channels (BGR), gray replicated
    return np.ascontiguousarray(img[:, :, ::-1])


def read_depth(path: str | Path, depth_scale: float = 1.0) -> np.ndarray:
    """16-bit depth image -> float32 depth in mm (= stored value * depth_scale); 0 means no depth."""
    raw = _imread(path, cv2.IMREAD_UNCHANGED)
    if raw.ndim != 2:
        raise BopFormatError(f"{path}: depth image must have one channel, got shape {raw.shape}")
    return (raw.astype(np.float64) * float(depth_scale)).astype(np.float32)


def read_mask(path: str | Path) -> np.ndarray:
    """Mask image (0 / 255) -> bool (H, W)."""
    return _imread(path, cv2.IMREAD_GRAYSCALE) > 0


def write_rgb(path: str | Path, rgb: np.ndarray, jpg_quality: int = 95) -> None:
    """Write an RGB uint8 (H, W, 3) image (or a gray (H, W) one); format from the extension."""
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or not (rgb.ndim == 2 or (rgb.ndim == 3 and rgb.shape[2] == 3)):
        raise BopFormatError(f"{path}: write_rgb needs uint8 (H, W, 3) or (H, W), got {rgb.dtype} {rgb.shape}")
    img = rgb if rgb.ndim == 2 else np.ascontiguousarray(rgb[:, :, ::-1])
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpg_quality)] if Path(path).suffix.lower() in (".jpg", ".jpeg") else []
    _imwrite(path, img, params)


def write_depth(path: str | Path, depth_mm: np.ndarray, depth_scale: float = 1.0) -> None:
    """Write depth (mm, 0 = none) as a 16-bit PNG of round(depth_mm / depth_scale)."""
    depth = np.asarray(depth_mm, dtype=np.float64)
    if depth.ndim != 2:
        raise BopFormatError(f"{path}: depth must be (H, W), got shape {depth.shape}")
    if not depth_scale > 0:
        raise BopFormatError(f"{path}: depth_scale must be > 0, got {depth_scale}")
    if not np.isfinite(depth).all():
        raise BopFormatError(f"{path}: depth contains NaN/inf")
    values = np.rint(depth / depth_scale)
    if values.size and (values.min() < 0 or values.max() > DEPTH_MAX):
        raise BopFormatError(
            f"{path}: depth / depth_scale spans [{values.min():.0f}, {values.max():.0f}], outside the 16-bit "
            f"range [0, {DEPTH_MAX}] (depth_scale {depth_scale}: max depth {DEPTH_MAX * depth_scale} mm)"
        )
    if Path(path).suffix.lower() != ".png":
        raise BopFormatError(f"{path}: depth images are written as .png")
    _imwrite(path, values.astype(np.uint16))


def write_mask(path: str | Path, mask: np.ndarray) -> None:
    """Write a bool (H, W) mask as a 0/255 PNG."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise BopFormatError(f"{path}: mask must be (H, W), got shape {mask.shape}")
    _imwrite(path, np.where(mask.astype(bool), 255, 0).astype(np.uint8))
