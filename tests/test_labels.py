"""Crop-resolution labels: the crop camera, the crop pixel grid, symmetry-canonical label poses, the
lossless label cache and ``hccepose labels``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from ray_reference import ray_triangle_hits

from hccepose.bop import (
    CameraInfo,
    ContinuousSymmetry,
    GTInfo,
    GTInstance,
    ModelInfo,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
)
from hccepose.bop.models_dir import save_models_dir
from hccepose.core.geometry import CropBox, canonical_label_pose, crop_camera, crop_pixel_grid, rotation_about_axis
from hccepose.mesh import Mesh, compute_model_info
from hccepose.render import (
    render_labels,
    render_object,
)

K = np.array([[520.0, 0.0, 161.3], [0.0, 515.0, 119.6], [0.0, 0.0, 1.0]])
W, H = 320, 240


def cylinder() -> tuple[Mesh, ModelInfo]:
    """64-sided cylinder about z (r 30, h 80) with a continuous z symmetry."""
    tm = trimesh.creation.cylinder(radius=30.0, height=80.0, sections=64)
    mesh = Mesh(tm.vertices, tm.faces, name="cylinder")
    info = compute_model_info(mesh, symmetries_continuous=[ContinuousSymmetry(np.array([0.0, 0.0, 1.0]),
                                                                              np.zeros(3))])
    return mesh, info


def box() -> tuple[Mesh, ModelInfo]:
    tm = trimesh.creation.box((60.0, 40.0, 30.0))
    mesh = Mesh(tm.vertices, tm.faces, name="box")
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])  # 180 degrees about z
    return mesh, compute_model_info(mesh, symmetries_discrete=[flip])


def pose(seed: int, z: float = 400.0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rotation_about_axis(rng.normal(size=3), rng.uniform(0.3, 3.0)), np.array([4.0, -3.0, z])


def ray_mesh_front(mesh: Mesh, R, t, K, points_uv: np.ndarray) -> np.ndarray:
    """Closed-form nearest ray/triangle hit (camera z, NaN on a miss) for rays through image points (N, 2)."""
    z = np.nan_to_num(ray_triangle_hits(mesh, K, R, t, points_uv, tol=1e-9), nan=np.inf).min(1)
    return np.where(np.isfinite(z), z, np.nan)


def label_frame(R, t, info) -> tuple[np.ndarray, np.ndarray]:
    """(A, b): object point x at the GT pose -> the same camera point in the canonical label pose's frame."""
    R_l, t_l = canonical_label_pose(R, t, info)
    return R_l.T @ R, R_l.T @ (t - t_l)


def test_labels_are_the_render_at_the_crop_camera():
    """The GT-pose render at the crop camera with coordinates in the label frame; for an exactly symmetric
    mesh (the box under its 180-degree turn) the same as rendering at the canonical pose itself."""
    mesh, info = box()
    crop = CropBox(150.2, 121.7, 97.3)
    K_crop = crop_camera(K, crop, 64)
    flipped = 0
    for seed in range(6):
        R, t = pose(seed)
        lab = render_labels(mesh, info, K, R, t, crop, 64)
        ref = render_object(mesh, K_crop, R, t, 64, 64, xyz_transform=label_frame(R, t, info))
        assert lab.mask.shape == (64, 64) and lab.front_xyz.dtype == np.float32
        assert lab.mask.sum() > 300
        assert np.array_equal(lab.mask, ref.mask)
        assert np.array_equal(lab.front_xyz, ref.front_xyz) and np.array_equal(lab.back_xyz, ref.back_xyz)
        R_l, t_l = canonical_label_pose(R, t, info)
        flipped += not np.allclose(R_l, R)
        at_label_pose = render_object(mesh, K_crop, R_l, t_l, 64, 64)
        assert (at_label_pose.mask != lab.mask).sum() <= 2  # only pixels exactly on an edge may differ
        both = at_label_pose.mask & lab.mask
        assert np.abs(at_label_pose.front_xyz - lab.front_xyz)[both].max() < 1e-3
        assert np.abs(at_label_pose.back_xyz - lab.back_xyz)[both].max() < 1e-3
    assert 0 < flipped < 6  # both branches of the symmetry were exercised


def test_labels_sample_the_image_at_the_crop_pixel_centres():
    """(1) A crop whose pixel centres fall on image pixels (side = 2 n, integer centre) equals the full-image
    render at those pixels. (2) An arbitrary crop: every crop pixel's front point is the closed-form hit of
    the ray through its image point from crop_pixel_grid."""
    mesh, _ = box()
    R, t = pose(2)
    full = render_object(mesh, K, R, t, W, H)
    n = 48
    crop = CropBox(160.0, 120.0, 2.0 * n)
    grid = crop_pixel_grid(crop, n)
    assert np.array_equal(grid, np.round(grid))
    cols, rows = grid[..., 0].astype(int), grid[..., 1].astype(int)
    lab = render_labels(mesh, None, K, R, t, crop, n)
    assert np.array_equal(lab.mask, full.mask[rows, cols]) and lab.mask.sum() > 300
    assert np.abs(lab.front_xyz - full.front_xyz[rows, cols]).max() < 1e-4
    assert np.abs(lab.back_xyz - full.back_xyz[rows, cols]).max() < 1e-4

    crop = CropBox(158.37, 117.91, 83.3)
    n = 32
    lab = render_labels(mesh, None, K, R, t, crop, n)
    uv = crop_pixel_grid(crop, n).reshape(-1, 2)
    z_ref = ray_mesh_front(mesh, R, t, K, uv).reshape(n, n)
    hit = ~np.isnan(z_ref)
    assert lab.mask.sum() > 200 and (lab.mask != hit).sum() <= 2  # only pixels grazing an edge may differ
    both = lab.mask & hit
    z = (lab.front_xyz[both].astype(np.float64) @ R.T + t)[:, 2]
    assert np.abs(z - z_ref[both]).max() < 1e-4


@pytest.mark.parametrize("make, angles", [
    (cylinder, (2 * np.pi * 5 / 64, 2 * np.pi * 37 / 64)),  # turns that map the 64-gon onto itself
    (box, (np.pi,)),  # the discrete 180-degree turn
])
def test_equivalent_poses_give_identical_labels(make, angles):
    mesh, info = make()
    R, t = pose(3)
    crop = CropBox(161.0, 119.0, 120.0)
    base = render_labels(mesh, info, K, R, t, crop, 64)
    assert base.mask.sum() > 500
    for a in angles:
        lab = render_labels(mesh, info, K, R @ rotation_about_axis([0.0, 0.0, 1.0], a), t, crop, 64)
        assert (lab.mask != base.mask).sum() <= 2
        both = lab.mask & base.mask
        assert np.abs(lab.front_xyz - base.front_xyz)[both].max() < 1e-3
        assert np.abs(lab.back_xyz - base.back_xyz)[both].max() < 1e-3
    # without canonicalisation the same silhouette carries different coordinates
    a = angles[0]
    plain = render_object(mesh, crop_camera(K, crop, 64), R @ rotation_about_axis([0, 0, 1], a), t, 64, 64)
    ref = render_object(mesh, crop_camera(K, crop, 64), R, t, 64, 64)
    assert (plain.mask != ref.mask).sum() <= 2
    assert np.abs(plain.front_xyz - ref.front_xyz)[plain.mask & ref.mask].max() > 10.0


def test_continuous_symmetry_any_angle_gives_the_same_labels_up_to_tessellation():
    """Any turn about the axis: the canonical label frame is the same; the 64-gon's silhouette and surface
    differ from the turned one only by the tessellation (sagitta 30 (1 - cos(pi / 64)) = 0.036 mm)."""
    mesh, info = cylinder()
    R, t = pose(6)
    crop = CropBox(161.0, 119.0, 120.0)
    base = render_labels(mesh, info, K, R, t, crop, 64)
    for a in (0.7, 2.0, 4.0):
        lab = render_labels(mesh, info, K, R @ rotation_about_axis([0.0, 0.0, 1.0], a), t, crop, 64)
        assert (lab.mask != base.mask).sum() <= 8
        both = lab.mask & base.mask
        for x, y in ((lab.front_xyz, base.front_xyz), (lab.back_xyz, base.back_xyz)):
            err = np.linalg.norm(x - y, axis=-1)[both]
            assert np.median(err) < 0.02 and np.percentile(err, 95) < 0.1


def test_render_labels_rejects_bad_input():
    mesh, info = box()
    R, t = pose(5)
    with pytest.raises(TypeError, match="CropBox"):
        render_labels(mesh, info, K, R, t, (1, 2, 3), 32)
    with pytest.raises(ValueError, match="out_size"):
        render_labels(mesh, info, K, R, t, CropBox(1, 2, 3), 0)
    with pytest.raises(ValueError, match="NaN"):
        render_labels(mesh, info, K, R, [np.nan, 0, 1], CropBox(1, 2, 3), 8)


def make_dataset(root: Path) -> list[tuple[int, int, int, int, np.ndarray, np.ndarray]]:
    """A tiny BOP dataset: two objects (cylinder id 1, box id 2), one scene of two 320x240 images with two
    instances each (poses only; the labels command reads no images). Returns the instances."""
    meshes, infos = zip(cylinder(), box())
    save_models_dir(root / "models", {1: meshes[0], 2: meshes[1]}, {1: infos[0], 2: infos[1]})
    scene = root / "train_pbr" / "000000"
    scene.mkdir(parents=True)
    cams, gts, gt_infos, out = {}, {}, {}, []
    for im_id in range(2):
        cams[im_id] = CameraInfo(K, 1.0, width=W, height=H)
        gts[im_id], gt_infos[im_id] = [], []
        for gt_id, obj_id in enumerate((1, 2)):
            R, t = pose(10 * im_id + gt_id, z=450.0)
            t = t + [60.0 * gt_id - 30.0, 0.0, 0.0]
            gts[im_id].append(GTInstance(obj_id, R, t))
            gt_infos[im_id].append(GTInfo((0, 0, 1, 1), (0, 0, 1, 1), 1, 1, 1, 1.0))  # box grown to the mask
            out.append((0, im_id, gt_id, obj_id, R, t))
    save_scene_camera(scene / "scene_camera.json", cams)
    save_scene_gt(scene / "scene_gt.json", gts)
    save_scene_gt_info(scene / "scene_gt_info.json", gt_infos)
    return out
