"""Training labels: front/back object coordinates over the full silhouette, rendered directly at crop
resolution under the symmetry-canonical label pose.

The mask here is the FULL silhouette; the training loader intersects it with the dataset's mask_visib.
Coordinates are float32 mm in the object frame (no quantisation).

Symmetric objects. The label pose (R_l, t_l) = (R R_s, R t_s + t) is the canonical equivalent of the GT pose
(``geometry.canonical_label_pose``). The mesh is rendered at the GT pose (R, t) -- so the silhouette is
pixel-exact with the image and with the dataset's masks even where the tessellation is not exactly symmetric
(a 64-gon "cylinder" turned by an arbitrary angle is not the same polygon) -- and every surface point x is
reported in the label frame, x' = R_l^T (R x + t - t_l) = R_s^T (x - t_s), which is the point of the
canonically posed object on the same pixel ray. For a mesh that is exactly symmetric this is identical to
rendering at (R_l, t_l).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hccepose.core.geometry import CropBox, canonical_label_pose, crop_camera
from hccepose.mesh import Mesh
from hccepose.render.maps import render_object
from hccepose.render.raster import check_pose


@dataclass
class LabelMaps:
    """``mask`` bool (n, n) full silhouette; ``front_xyz``/``back_xyz`` float32 (n, n, 3) object-frame mm
    (0 outside the mask)."""

    mask: np.ndarray
    front_xyz: np.ndarray
    back_xyz: np.ndarray


def label_pose(R, t, info) -> tuple[np.ndarray, np.ndarray]:
    """The pose the labels are rendered at: the symmetry-canonical equivalent of (R, t) (``info``: a
    ModelInfo, a list of symmetry transforms, or None for no symmetry)."""
    R, t = check_pose(R, t)
    if info is None:
        return R, t
    return canonical_label_pose(R, t, info)


def render_labels(mesh: Mesh, info, K, R, t, crop: CropBox, out_size: int) -> LabelMaps:
    """Labels of one instance for the square ``crop`` resampled to ``out_size`` x ``out_size``.

    Rendered directly with the crop camera ``geometry.crop_camera(K, crop, out_size)``, so crop pixel k is
    sampled exactly at the image point ``geometry.crop_pixel_grid(crop, out_size)[.., k]``; coordinates in
    the frame of the canonical label pose (see the module docstring; ``info``: ModelInfo, a list of symmetry
    transforms, or None).
    """
    if not isinstance(crop, CropBox):
        raise TypeError(f"crop must be a hccepose.core.geometry.CropBox, got {type(crop).__name__}")
    if isinstance(out_size, bool) or int(out_size) != out_size or out_size <= 0:
        raise ValueError(f"out_size must be a positive integer, got {out_size!r}")
    R, t = check_pose(R, t)
    R_l, t_l = label_pose(R, t, info)
    K_crop = crop_camera(np.asarray(K, dtype=np.float64), crop, int(out_size))
    r = render_object(mesh, K_crop, R, t, int(out_size), int(out_size), xyz_transform=label_transform(R, t, R_l, t_l))
    return LabelMaps(r.mask, r.front_xyz, r.back_xyz)


def label_transform(R, t, R_l, t_l) -> tuple[np.ndarray, np.ndarray] | None:
    """(A, b) with x_label = A x + b = R_l^T (R x + t - t_l); None when the label pose is the pose itself."""
    A = R_l.T @ R
    b = R_l.T @ (t - t_l)
    if np.array_equal(R_l, R) and np.array_equal(t_l, t):
        return None
    return A, b


# ------------------------------------------------------------------------------------------------ cache files
