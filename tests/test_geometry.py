"""hccepose.core.geometry: crop <-> image pixel mapping, symmetry expansion, label-pose canonicaliser, rotation
check and mask boxes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hccepose.core.geometry import (
    EMPTY_BOX,
    ROTATION_TOL,
    CropBox,
    canonical_label_pose,
    crop_affine,
    crop_camera,
    crop_pixel_grid,
    is_rotation,
    mask_box,
    pose_distance,
    project,
    rotation_about_axis,
    rotation_problem,
    square_crop,
    symmetry_transforms,
)
from hccepose.core.model_info import ContinuousSymmetry, ModelInfo


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _flip(axis, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 180-degree rotation about a line through offset (BOP discrete symmetry with translation)."""
    r = rotation_about_axis(axis, np.pi)
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = np.asarray(offset) - r @ np.asarray(offset)
    return m


# --- crops -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("crop,n", [(CropBox(100.5, 80.0, 64.0), 64), (CropBox(321.3, 97.8, 173.2), 128),
                                    (square_crop([10, 20, 50, 30]), 256)])
def test_crop_pixel_grid_is_inverse_of_affine(crop: CropBox, n: int) -> None:
    grid = crop_pixel_grid(crop, n)
    assert grid.shape == (n, n, 2)
    pts = np.concatenate([grid.reshape(-1, 2), np.ones((n * n, 1))], axis=1) @ crop_affine(crop, n).T
    jj, ii = np.meshgrid(np.arange(n), np.arange(n))  # pixel (column k = jj, row = ii)
    np.testing.assert_allclose(pts[:, 0], jj.ravel(), atol=1e-9)
    np.testing.assert_allclose(pts[:, 1], ii.ravel(), atol=1e-9)
    # crop pixel k's centre is cx - s/2 + (k + 1/2) s/n
    np.testing.assert_allclose(grid[0, :, 0], crop.cx - crop.side / 2 + (np.arange(n) + 0.5) * crop.side / n)


def test_crop_camera_projects_consistently() -> None:
    rng = np.random.default_rng(0)
    K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
    crop, n = CropBox(300.2, 260.7, 143.0), 128
    pts = rng.uniform([-50, -50, 600], [50, 50, 900], (20, 3))
    uv = project(K, np.eye(3), np.zeros(3), pts)
    mapped = np.concatenate([uv, np.ones((20, 1))], axis=1) @ crop_affine(crop, n).T
    uv_crop = project(crop_camera(K, crop, n), np.eye(3), np.zeros(3), pts)
    np.testing.assert_allclose(uv_crop, mapped[:, :2], atol=1e-9)


@pytest.mark.parametrize("side,cx,cy,expected", [(64, 100.5, 80.5, (51, 31)), (128, 101.0, 81.0, (41, 31))])
def test_warp_affine_puts_pixel_where_formula_says(side: int, cx: float, cy: float, expected) -> None:
    n, (u0, v0) = 64, (120, 80)
    img = np.zeros((200, 300), np.uint8)
    img[v0, u0] = 255
    crop = CropBox(cx, cy, float(side))
    A = crop_affine(crop, n)
    k = A @ np.array([u0, v0, 1.0])
    assert tuple(k[:2]) == pytest.approx(expected)  # (u - cx + s/2) n/s - 1/2
    out = cv2.warpAffine(img, A[:2], (n, n), flags=cv2.INTER_LINEAR)
    assert out[expected[1], expected[0]] == 255
    assert int(out.sum()) == 255  # nothing else lit


# --- symmetry expansion --------------------------------------------------------------------------------------


def _info(disc=(), cont=()) -> ModelInfo:
    return ModelInfo(diameter=100.0, min_xyz=np.array([-20.0, -30.0, -40.0]), size_xyz=np.array([40.0, 60.0, 80.0]),
                     symmetries_discrete=[np.asarray(m).ravel() for m in disc],
                     symmetries_continuous=list(cont))


def test_symmetry_counts() -> None:
    ident = symmetry_transforms(_info())
    assert len(ident) == 1
    np.testing.assert_array_equal(ident[0][0], np.eye(3))
    np.testing.assert_array_equal(ident[0][1], np.zeros(3))
    box = _info(disc=[_flip([1, 0, 0]), _flip([0, 1, 0]), _flip([0, 0, 1])])
    assert len(symmetry_transforms(box)) == 4
    cyl = _info(disc=[_flip([1, 0, 0])], cont=[ContinuousSymmetry(np.array([0, 0, 1.0]), np.zeros(3))])
    trans = symmetry_transforms(cyl)
    assert len(trans) == 2 * int(np.ceil(np.pi / 0.01)) == 630
    np.testing.assert_allclose(trans[0][0], np.eye(3), atol=1e-15)  # identity first
    assert len(symmetry_transforms(cyl, max_sym_disc_step=0.1)) == 2 * 32
    for r, _ in trans:
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)


def _box_corners(lo, hi) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], float)


def _same_set(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    return bool(np.all(d.min(1) < tol) and np.all(d.min(0) < tol))


def test_discrete_transforms_map_box_onto_itself() -> None:
    # box [0, 40] x [-30, 30] x [-40, 40]: its 180-degree flips are about axes through (20, 0, 0)
    c = np.array([20.0, 0.0, 0.0])
    corners = _box_corners([0, -30, -40], [40, 30, 40])
    info = _info(disc=[_flip([1, 0, 0], c), _flip([0, 1, 0], c), _flip([0, 0, 1], c)])
    trans = symmetry_transforms(info)
    assert any(np.linalg.norm(t) > 1 for _, t in trans)  # translations really used
    for r, t in trans:
        assert _same_set(corners @ r.T + t, corners)
    # a transform that is not a symmetry moves corners
    r = rotation_about_axis([0, 0, 1], np.pi / 2)
    assert not _same_set(corners @ r.T, corners)


def _cylinder_points(offset, radius=25.0, half_h=30.0, n=64) -> np.ndarray:
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(phi), radius * np.sin(phi), np.zeros(n)], -1)
    return np.concatenate([ring + [0, 0, half_h], ring - [0, 0, half_h]]) + offset


def _on_cylinder(p: np.ndarray, offset, radius=25.0, half_h=30.0) -> bool:
    q = p - offset
    return bool(np.allclose(np.hypot(q[:, 0], q[:, 1]), radius, atol=1e-9)
                and np.allclose(np.abs(q[:, 2]), half_h, atol=1e-9))


def _cylinder_info(offset) -> ModelInfo:
    return _info(disc=[_flip([1, 0, 0], offset)], cont=[ContinuousSymmetry(np.array([0, 0, 2.0]), np.asarray(offset))])


def test_continuous_transforms_with_offset_keep_cylinder() -> None:
    offset = np.array([10.0, -5.0, 3.0])
    pts = _cylinder_points(offset)
    trans = symmetry_transforms(_cylinder_info(offset))
    assert len(trans) == 630
    for r, t in trans:
        assert _on_cylinder(pts @ r.T + t, offset)
    # the 315 continuous samples are rotations by i 2 pi / 315
    angles = [pose_distance(np.eye(3), 0, r, 0)[0] for r, _ in trans[:315]]
    assert max(angles) == pytest.approx(np.pi - np.pi / 315, abs=1e-9)


# --- canonicaliser -------------------------------------------------------------------------------------------


def test_canonical_without_symmetry_is_identity_map() -> None:
    rng = np.random.default_rng(1)
    R, t = _random_rotation(rng), rng.normal(size=3)
    Rc, tc = canonical_label_pose(R, t, _info())
    np.testing.assert_array_equal(Rc, R)
    np.testing.assert_array_equal(tc, t)


def test_canonical_discrete_invariant() -> None:
    rng = np.random.default_rng(2)
    c = np.array([20.0, 0.0, 0.0])
    info = _info(disc=[_flip([1, 0, 0], c), _flip([0, 1, 0], c), _flip([0, 0, 1], c)])
    trans = symmetry_transforms(info)
    for _ in range(20):
        R, t = _random_rotation(rng), rng.uniform(-100, 100, 3) + [0, 0, 800]
        outs = [canonical_label_pose(R @ rs, R @ ts + t, info) for rs, ts in trans]
        for Rc, tc in outs:
            np.testing.assert_allclose(Rc, outs[0][0], atol=1e-12)
            np.testing.assert_allclose(tc, outs[0][1], atol=1e-9)
        Rc, _ = outs[0]
        assert np.trace(Rc) >= max(np.trace(R @ rs) for rs, _ in trans) - 1e-12
        # the list-of-transforms form agrees
        Rl, tl = canonical_label_pose(R, t, trans)
        np.testing.assert_allclose(Rl, Rc, atol=1e-12)
        np.testing.assert_allclose(tl, outs[0][1], atol=1e-9)


def test_canonical_continuous_exact_and_invariant() -> None:
    rng = np.random.default_rng(3)
    offset = np.array([10.0, -5.0, 3.0])
    info = _cylinder_info(offset)
    sampled = symmetry_transforms(info)
    flip = np.asarray(info.symmetries_discrete[0]).reshape(4, 4)
    pts = _cylinder_points(offset)
    for _ in range(20):
        R, t = _random_rotation(rng), rng.uniform(-100, 100, 3) + [0, 0, 800]
        Rc, tc = canonical_label_pose(R, t, info)
        # exact beats (or ties) the 630-sample grid
        assert np.trace(Rc) >= max(np.trace(R @ rs) for rs, _ in sampled) - 1e-12
        # the canonical pose is a symmetric equivalent: it maps the model's surface where (R, t) does
        rs, ts = R.T @ Rc, R.T @ (tc - t)
        assert _on_cylinder(pts @ rs.T + ts, offset)
        # random equivalents off the sampling grid map to the same canonical pose
        for k in range(6):
            rcont = rotation_about_axis([0, 0, 1], rng.uniform(0, 2 * np.pi))
            tcont = offset - rcont @ offset
            rd, td = (flip[:3, :3], flip[:3, 3]) if k % 2 else (np.eye(3), np.zeros(3))
            r_s, t_s = rcont @ rd, rcont @ td + tcont
            R2, t2 = canonical_label_pose(R @ r_s, R @ t_s + t, info)
            dr, dt = pose_distance(R2, t2, Rc, tc)
            assert dr < 1e-9 and dt < 1e-7


def test_canonical_bad_pose_raises() -> None:
    with pytest.raises(ValueError, match="finite 3x3"):
        canonical_label_pose(np.full((3, 3), np.nan), np.zeros(3), _info())
    with pytest.raises(ValueError, match="symmetries_discrete\\[0\\]"):
        symmetry_transforms(_info(disc=[np.eye(3)]))
    with pytest.raises(ValueError, match="max_sym_disc_step"):
        symmetry_transforms(_info(), max_sym_disc_step=0.0)


# ---------------------------------------------------------------------------------------- rotations, mask boxes


def test_is_rotation_accepts_rotations_and_rounded_ones():
    rng = np.random.default_rng(3)
    for _ in range(20):
        R = rotation_about_axis(rng.normal(size=3), rng.uniform(-np.pi, np.pi))
        assert is_rotation(R) and rotation_problem(R) is None
        assert is_rotation(np.round(R, 4))  # BOP files written with 4 decimals still read
    assert is_rotation(np.eye(3))


def test_is_rotation_rejects_scaling_reflection_shear_and_nan():
    assert rotation_problem(np.diag([1.0, 2.0, 1.0])).startswith("not orthonormal")
    assert rotation_problem(np.diag([-1.0, 1.0, 1.0])) == "not a rotation (det = -1)"
    shear = np.eye(3)
    shear[0, 1] = 10 * ROTATION_TOL
    assert not is_rotation(shear)
    nan = np.eye(3)
    nan[1, 1] = np.nan
    assert rotation_problem(nan).startswith("not orthonormal")
    assert not is_rotation(np.eye(2))


def test_rotation_tolerance_is_the_largest_entry_of_RRt_minus_I():
    e = 0.5 * ROTATION_TOL  # (1 + e)^2 - 1 ~ 2e: at the tolerance, just inside and just outside
    assert is_rotation(np.diag([1.0 + 0.49 * ROTATION_TOL, 1.0, 1.0]))
    assert not is_rotation(np.diag([1.0 + 0.51 * ROTATION_TOL, 1.0, 1.0]))
    assert is_rotation(np.diag([1.0 + e, 1.0, 1.0]), tol=4 * ROTATION_TOL)
    assert not is_rotation(np.diag([1.0 + e, 1.0, 1.0]), tol=0.1 * ROTATION_TOL)


def test_mask_box_is_bops_inclusive_box():
    mask = np.zeros((10, 12), dtype=bool)
    assert mask_box(mask) == EMPTY_BOX == (-1, -1, -1, -1)
    assert mask_box(mask, 5, 7) == EMPTY_BOX  # an empty mask has no box wherever it lies
    mask[4, 3] = True
    assert mask_box(mask) == (3, 4, 0, 0)  # one pixel: width and height 0
    mask[6, 9] = True
    mask[2, 5] = True
    assert mask_box(mask) == (3, 2, 6, 4)
    assert mask_box(mask, x0=10, y0=-2) == (13, 0, 6, 4)
    assert mask_box(mask.astype(np.uint8) * 255) == (3, 2, 6, 4)
    assert all(type(v) is int for v in mask_box(mask))


def test_full_rotation_from_two_continuous_axes_and_its_label_pose():
    from hccepose.core.geometry import FullRotation, full_rotation

    c = np.array([4.0, -2.0, 7.0])
    z = ContinuousSymmetry(axis=np.array([0.0, 0.0, 1.0]), offset=c)
    x = ContinuousSymmetry(axis=np.array([2.0, 0.0, 0.0]), offset=c + np.array([5.0, 0.0, 0.0]))
    info = ModelInfo(diameter=50.0, min_xyz=np.zeros(3), size_xyz=np.ones(3), symmetries_continuous=[z, x])
    group = full_rotation(info)
    assert isinstance(group, FullRotation) and np.allclose(group.centre, c)
    assert full_rotation(ModelInfo(diameter=50.0, min_xyz=np.zeros(3), size_xyz=np.ones(3),
                                   symmetries_continuous=[z])) is None
    parallel = ContinuousSymmetry(axis=np.array([0.0, 0.0, -1.0]), offset=c)
    assert full_rotation(ModelInfo(diameter=50.0, min_xyz=np.zeros(3), size_xyz=np.ones(3),
                                   symmetries_continuous=[z, parallel])) is None
    apart = ContinuousSymmetry(axis=np.array([1.0, 0.0, 0.0]), offset=c + np.array([0.0, 3.0, 0.0]))
    with pytest.raises(ValueError, match="symmetries_continuous\\[0\\] and \\[1\\].* 3 mm apart"):
        full_rotation(ModelInfo(diameter=50.0, min_xyz=np.zeros(3), size_xyz=np.ones(3),
                                symmetries_continuous=[z, apart]))
    R, t = rotation_about_axis((1.0, -2.0, 0.5), 1.1), np.array([10.0, 20.0, 500.0])
    R_l, t_l = canonical_label_pose(R, t, info)
    assert np.allclose(R_l, np.eye(3)) and np.allclose(R_l @ c + t_l, R @ c + t)  # the centre stays put
