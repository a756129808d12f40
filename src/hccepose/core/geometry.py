"""Rigid transforms, projection, square crops, rotation checks and mask boxes.

Conventions (see ARCHITECTURE.md): poses map model to camera, ``x_cam = R @ x_model + t`` (mm);
pixel (i, j) (column, row) has its centre at image point (u, v) = (i, j).

Crops. A square crop is given by its centre ``(cx, cy)`` in image points and its side ``s`` in pixels: it
covers the image-point interval ``[cx - s/2, cx + s/2]`` (image pixel i spans ``[i - 1/2, i + 1/2]``).
Resampled to ``n x n`` pixels, crop pixel ``k`` (column) covers ``[cx - s/2 + k s/n, cx - s/2 + (k+1) s/n]``,
so its centre is the image point ``u = cx - s/2 + (k + 1/2) s/n``; the same holds for rows. Equivalently the
crop camera is ``K_crop = A @ K`` with ``A = [[n/s, 0, (s/2 - cx) n/s - 1/2], [0, n/s, (s/2 - cy) n/s - 1/2],
[0, 0, 1]]``. :func:`crop_affine` is the single place where this mapping is written.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CropBox:
    """A square crop window: centre (cx, cy) in image points (pixel centres at integers), side in pixels."""

    cx: float
    cy: float
    side: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.cx) and np.isfinite(self.cy) and np.isfinite(self.side)) or self.side <= 0:
            raise ValueError(f"invalid crop box (cx={self.cx}, cy={self.cy}, side={self.side})")


def box_centre(box_xywh) -> tuple[float, float]:
    """Centre of a BOP box [x_min, y_min, w, h] (w = x_max - x_min) in image points."""
    x, y, w, h = (float(v) for v in box_xywh)
    return x + w / 2.0, y + h / 2.0


def square_crop(box_xywh, scale: float = 1.5) -> CropBox:
    """The square crop around a BOP box: side = scale * max(w, h), centred on the box centre."""
    if len(box_xywh) != 4:
        raise ValueError(f"box must be [x, y, w, h], got {box_xywh!r}")
    x, y, w, h = (float(v) for v in box_xywh)
    if not np.all(np.isfinite([x, y, w, h])) or w <= 0 or h <= 0:
        raise ValueError(f"box must have finite values and positive width/height, got {box_xywh!r}")
    cx, cy = box_centre(box_xywh)
    return CropBox(cx, cy, scale * max(w, h))


def crop_affine(crop: CropBox, out_size: int) -> np.ndarray:
    """3x3 matrix A mapping image points to crop-pixel points (both with pixel centres at integers).

    Crop pixel k's centre is u = cx - s/2 + (k + 1/2) s/n, so ``k = (u - cx + s/2) n/s - 1/2``.
    Use with ``cv2.warpAffine(img, A[:2], (n, n))`` (OpenCV also puts pixel centres at integers) and
    ``K_crop = A @ K``.
    """
    a = out_size / crop.side
    bx = (crop.side / 2.0 - crop.cx) * a - 0.5
    by = (crop.side / 2.0 - crop.cy) * a - 0.5
    return np.array([[a, 0.0, bx], [0.0, a, by], [0.0, 0.0, 1.0]])


def crop_pixel_grid(crop: CropBox, out_size: int) -> np.ndarray:
    """Image points (u, v) of every crop pixel centre, shape (n, n, 2), [..., 0] = u (column)."""
    A_inv = np.linalg.inv(crop_affine(crop, out_size))
    k = np.arange(out_size, dtype=np.float64)
    u = A_inv[0, 0] * k + A_inv[0, 2]
    v = A_inv[1, 1] * k + A_inv[1, 2]
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv], axis=-1)


def crop_camera(K: np.ndarray, crop: CropBox, out_size: int) -> np.ndarray:
    """Intrinsics of the crop seen as an out_size x out_size image: K_crop = A @ K."""
    return crop_affine(crop, out_size) @ np.asarray(K, dtype=np.float64)


def transform_points(R: np.ndarray, t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """x_cam = R x + t for points (N, 3)."""
    return np.asarray(points, dtype=np.float64) @ np.asarray(R, dtype=np.float64).T + np.asarray(t).reshape(1, 3)


def project(K: np.ndarray, R: np.ndarray, t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N, 2) of model points (N, 3) under pose (R, t) and intrinsics K."""
    cam = transform_points(R, t, points)
    uvw = cam @ np.asarray(K, dtype=np.float64).T
    return uvw[:, :2] / uvw[:, 2:3]


# --------------------------------------------------------------------------------------------------------------
# Rotations and mask boxes: the checks and the box every reader and writer of BOP files shares.

#: Largest entry of |R R^T - I| a rotation may have. BOP files store R with 6-8 significant digits (some writers
#: fewer), so a tight tolerance would reject real files; 1e-3 still rejects any scaling or shear.
ROTATION_TOL = 1e-3

#: The largest |t| entry (mm) a pose may have: 10 km. Farther is not a camera's view of an object, and numbers
#: beyond it (1e308) overflow the renderer's and the metrics' arithmetic.
MAX_TRANSLATION_MM = 1e7


def translation_problem(t: np.ndarray) -> str | None:
    """Why ``t`` (3,) in mm is not a physically possible translation (not finite, or an entry beyond
    :data:`MAX_TRANSLATION_MM`), or None when it is one."""
    t = np.asarray(t, dtype=np.float64)
    if not np.isfinite(t).all():
        return f"holds NaN/inf: {t.tolist()}"
    if np.abs(t).max(initial=0.0) > MAX_TRANSLATION_MM:
        return f"has an entry beyond {MAX_TRANSLATION_MM:g} mm (|t| must be at most 10 km): {t.tolist()}"
    return None


#: BOP's box of an empty mask (scene_gt_info.json's ``bbox_obj`` / ``bbox_visib`` of an unseen instance).
EMPTY_BOX = (-1, -1, -1, -1)


def rotation_problem(R, tol: float = ROTATION_TOL) -> str | None:
    """None when the 3x3 ``R`` is a rotation (max |R R^T - I| <= ``tol`` and det R > 0), else what is wrong,
    in words (``"not orthonormal (...)"`` / ``"not a rotation (det = ...)"``). NaN / inf is not orthonormal."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        return f"not a 3x3 matrix (shape {R.shape})"
    err = float(np.abs(R @ R.T - np.eye(3)).max())
    if not err <= tol:
        return f"not orthonormal (max |R R^T - I| = {err:.3g})"
    det = float(np.linalg.det(R))
    if not det > 0:
        return f"not a rotation (det = {det:.6g})"
    return None


def is_rotation(R, tol: float = ROTATION_TOL) -> bool:
    """True when ``R`` is a rotation: orthonormal within ``tol`` (max |R R^T - I|) and det R > 0."""
    return rotation_problem(R, tol) is None


def mask_box(mask: np.ndarray, x0: int = 0, y0: int = 0) -> tuple[int, int, int, int]:
    """BOP box ``(x_min, y_min, x_max - x_min, y_max - y_min)`` (ints, pixels) of the non-zero pixels of a 2-D
    mask whose pixel (0, 0) is image pixel (x0, y0); :data:`EMPTY_BOX` for an empty mask. A single pixel has
    width and height 0 (BOP's scene_gt_info convention)."""
    rows, cols = np.any(mask, axis=1), np.any(mask, axis=0)
    if not rows.any():
        return EMPTY_BOX
    ys, xs = np.flatnonzero(rows), np.flatnonzero(cols)
    return (int(xs[0] + x0), int(ys[0] + y0), int(xs[-1] - xs[0]), int(ys[-1] - ys[0]))


# --------------------------------------------------------------------------------------------------------------
# Symmetries. A symmetry (R_s, t_s) maps the model onto itself: the pose (R, t) looks the same as
# (R R_s, R t_s + t). BOP lists discrete ones as 4x4 matrices (mm) and continuous ones as axis + offset.


def rotation_about_axis(axis, angle: float) -> np.ndarray:
    """Rotation by ``angle`` (radians, right-handed) about the direction ``axis`` (normalised here)."""
    a = np.asarray(axis, dtype=np.float64).reshape(3)
    norm = np.linalg.norm(a)
    if not np.isfinite(norm) or norm == 0:
        raise ValueError(f"rotation axis must be a finite non-zero 3-vector, got {axis!r}")
    a = a / norm
    k = _skew(a)
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _discrete_parts(info) -> list[tuple[np.ndarray, np.ndarray]]:
    """Identity, then info.symmetries_discrete as (R, t) pairs (validated)."""
    parts = [(np.eye(3), np.zeros(3))]
    for k, sym in enumerate(info.symmetries_discrete):
        m = np.asarray(sym, dtype=np.float64)
        if m.size != 16 or not np.all(np.isfinite(m)):
            raise ValueError(f"symmetries_discrete[{k}] must be 16 finite numbers (a 4x4 matrix), got {sym!r}")
        m = m.reshape(4, 4)
        parts.append((m[:3, :3].copy(), m[:3, 3].copy()))
    return parts


def _continuous_parts(info) -> list[tuple[np.ndarray, np.ndarray]]:
    """(unit axis, offset mm) per continuous symmetry (validated)."""
    out = []
    for k, sym in enumerate(info.symmetries_continuous):
        axis = np.asarray(sym.axis, dtype=np.float64).reshape(-1)
        offset = np.asarray(sym.offset, dtype=np.float64).reshape(-1)
        if axis.size != 3 or offset.size != 3 or not (np.all(np.isfinite(axis)) and np.all(np.isfinite(offset))):
            raise ValueError(f"symmetries_continuous[{k}] needs a finite 3-vector axis and offset, got {sym!r}")
        if np.linalg.norm(axis) == 0:
            raise ValueError(f"symmetries_continuous[{k}] has a zero axis")
        out.append((axis / np.linalg.norm(axis), offset))
    return out


#: largest distance (mm) between two continuous symmetry axes that still count as meeting in one point
AXES_MEET_MM = 1e-3


@dataclass(frozen=True)
class FullRotation:
    """The symmetry group of a sphere-like object: every rotation about ``centre`` (mm, model frame), SO(3).

    BOP's models_info has no entry for it: it is written as continuous symmetries about two (or more)
    non-parallel axes through the centre, which together generate every rotation about it, and read back from
    them (:func:`full_rotation`)."""

    centre: np.ndarray

    def transform(self, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The symmetry (R, t mm) of the rotation ``R`` about the centre: x -> R (x - c) + c."""
        return R, self.centre - R @ self.centre


def full_rotation(info) -> FullRotation | None:
    """The full rotation group when ``info``'s continuous symmetries have two or more non-parallel axes (they
    must then meet in one point, within :data:`AXES_MEET_MM`; else ValueError naming them); None otherwise.
    Discrete symmetries beside them add nothing (every rotation about the centre is already a symmetry)."""
    parts = _continuous_parts(info)
    if len(parts) < 2:
        return None
    axes = np.stack([a for a, _ in parts])
    if np.linalg.matrix_rank(axes, tol=1e-6) < 2:
        return None
    for i in range(len(parts)):
        for j in range(i + 1, len(parts)):
            (a, o), (b, q) = parts[i], parts[j]
            n = np.cross(a, b)
            if np.linalg.norm(n) > 1e-6:
                gap = abs(float((q - o) @ n)) / float(np.linalg.norm(n))
                if gap > AXES_MEET_MM * max(1.0, float(np.linalg.norm(o))):
                    raise ValueError(f"symmetries_continuous[{i}] and [{j}]: their axes pass {gap:.3g} mm apart; "
                                     f"continuous symmetries about several axes must share one centre (every "
                                     f"rotation about it)")
    # the point closest to every axis line: sum_i (I - a_i a_i^T) (p - o_i) = 0
    A = sum(np.eye(3) - np.outer(a, a) for a, _ in parts)
    b = sum((np.eye(3) - np.outer(a, a)) @ o for a, o in parts)
    centre = np.linalg.lstsq(A, b, rcond=None)[0]
    return FullRotation(centre=centre)


def symmetry_transforms(info, max_sym_disc_step: float = 0.01) -> list[tuple[np.ndarray, np.ndarray]]:
    """The symmetry transforms (R, t mm) as BOP samples them; identity first.

    Discrete: identity + info.symmetries_discrete. Each continuous symmetry adds n = ceil(pi / step) rotations
    R_i by i 2 pi / n (i = 0..n-1) about its axis with t_i = -R_i offset + offset; every continuous sample is
    combined with every discrete part: R = R_cont R_disc, t = R_cont t_disc + t_cont. (Older bop_toolkit
    versions skip i = 0, dropping the identity; this follows the current one.) A sphere-like object
    (:func:`full_rotation`) gets the same samples of its circles, as BOP's tools read it; the pose errors use
    the whole group instead (:func:`hccepose.evaluate.pose_errors.mssd_mspd` with a :class:`FullRotation`).
    """
    if not np.isfinite(max_sym_disc_step) or max_sym_disc_step <= 0:
        raise ValueError(f"max_sym_disc_step must be positive, got {max_sym_disc_step!r}")
    disc = _discrete_parts(info)
    cont = []
    n = int(np.ceil(np.pi / max_sym_disc_step))
    for axis, offset in _continuous_parts(info):
        for i in range(n):
            r = rotation_about_axis(axis, i * 2.0 * np.pi / n)
            cont.append((r, offset - r @ offset))
    if not cont:
        return disc
    return [(rc @ rd, rc @ td + tc) for rd, td in disc for rc, tc in cont]


def canonical_label_pose(R, t, info_or_transforms) -> tuple[np.ndarray, np.ndarray]:
    """Among the symmetric equivalents (R R_s, R t_s + t) of a pose, the one whose rotation is closest to
    the identity in Frobenius norm (i.e. with the largest trace).

    ``info_or_transforms``: a ModelInfo (continuous symmetries solved exactly: for a discrete part R_d and
    M = R_d R, tr(R R_axis(theta) R_d) = A cos(theta) + B sin(theta) + C is maximised at atan2(B, A); a
    sphere-like one, :func:`full_rotation`, or a :class:`FullRotation`: the identity rotation, t + R c - c), or
    a list of (R_s, t_s) transforms to choose from. No symmetries: the pose unchanged.
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,) or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise ValueError(f"pose must be a finite 3x3 R and 3-vector t, got shapes {R.shape}, {t.shape}")
    group = info_or_transforms if isinstance(info_or_transforms, FullRotation) else (
        None if isinstance(info_or_transforms, (list, tuple)) else full_rotation(info_or_transforms))
    if group is not None:  # every rotation about the centre: R_s = R^T makes the rotation the identity
        rs, ts = group.transform(R.T)
        return R @ rs, R @ ts + t
    if isinstance(info_or_transforms, (list, tuple)):
        candidates = [(np.asarray(rs, dtype=np.float64), np.asarray(ts, dtype=np.float64).reshape(3))
                      for rs, ts in info_or_transforms]
        if not candidates:
            return R.copy(), t.copy()
    else:
        disc = _discrete_parts(info_or_transforms)
        cont = _continuous_parts(info_or_transforms)
        if not cont:
            candidates = disc
        else:
            candidates = []
            for rd, td in disc:
                m = rd @ R
                for axis, offset in cont:
                    aMa = axis @ m @ axis
                    theta = np.arctan2(np.trace(m @ _skew(axis)), np.trace(m) - aMa)
                    rc = rotation_about_axis(axis, theta)
                    candidates.append((rc @ rd, rc @ td + offset - rc @ offset))
    traces = [np.trace(R @ rs) for rs, _ in candidates]
    rs, ts = candidates[int(np.argmax(traces))]
    return R @ rs, R @ ts + t


def pose_distance(R1, t1, R2, t2) -> tuple[float, float]:
    """(rotation angle between R1 and R2 in radians, |t1 - t2| in mm).

    Uses |R1 - R2|_F = 2 sqrt(2) sin(angle / 2), accurate for small angles (unlike arccos of the trace).
    """
    d = np.linalg.norm(np.asarray(R1, dtype=np.float64) - np.asarray(R2, dtype=np.float64))
    angle = 2.0 * np.arcsin(min(1.0, d / (2.0 * np.sqrt(2.0))))
    return float(angle), float(np.linalg.norm(np.asarray(t1, dtype=np.float64) - np.asarray(t2, dtype=np.float64)))
