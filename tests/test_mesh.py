"""hccepose.mesh: exact diameter, file round trips, scale, centring, models_info and models/ folders, errors."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from hccepose.bop.models_dir import load_models_dir, save_models_dir
from hccepose.mesh import (
    Mesh,
    MeshError,
    centred,
    compute_model_info,
    diameter,
    load_mesh,
    save_mesh,
    shift_symmetries,
    symmetry_error,
)


def _brute_diameter(p: np.ndarray) -> float:
    return float(np.sqrt(max(((p[i] - p) ** 2).sum(axis=1).max() for i in range(len(p)))))


def _box(size=(30.0, 50.0, 70.0), centre=(0.0, 0.0, 0.0)) -> Mesh:
    tm = trimesh.creation.box(extents=size)
    rng = np.random.default_rng(0)
    return Mesh(tm.vertices + np.asarray(centre), tm.faces, rng.integers(0, 256, (8, 3)), name="box")


def _sphere(radius=40.0, subdivisions=3, colors=True) -> Mesh:
    tm = trimesh.creation.icosphere(subdivisions, radius=radius)
    col = np.random.default_rng(1).integers(0, 256, (len(tm.vertices), 3)) if colors else None
    return Mesh(tm.vertices, tm.faces, col, name="sphere")


def test_diameter_box_is_space_diagonal():
    assert diameter(_box().vertices) == pytest.approx(np.sqrt(30**2 + 50**2 + 70**2), abs=1e-9)


def test_diameter_icosphere_is_2r():
    s = _sphere(40.0, 3)  # icosphere vertices lie on the sphere; antipodal pairs exist
    assert diameter(s.vertices) == pytest.approx(80.0, abs=1e-9)


@pytest.mark.parametrize("kind", ["cube", "sphere_shell", "offset_shell", "flat", "line", "two"])
def test_diameter_exact_against_brute_force(kind):
    rng = np.random.default_rng(7)
    if kind == "cube":
        p = rng.uniform(-50, 50, (3000, 3)) * [1.0, 0.6, 0.3]
    elif kind in ("sphere_shell", "offset_shell"):  # every point on the hull: the cell-pruned path
        p = rng.normal(size=(4000, 3))
        p = 50 * p / np.linalg.norm(p, axis=1, keepdims=True) * [1.0, 0.9, 0.8]
        if kind == "offset_shell":
            p += [1e4, -3e3, 500.0]
    elif kind == "flat":  # the hull fails: all pairs
        p = rng.uniform(-50, 50, (1500, 2)) @ np.array([[1.0, 0.2, 0.3], [0.0, 1.0, -0.5]])
    elif kind == "line":
        p = np.outer(rng.uniform(-10, 30, 200), [1.0, 2.0, -2.0])
    else:
        p = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    assert diameter(p) == pytest.approx(_brute_diameter(p), rel=1e-12, abs=1e-12)


def test_diameter_single_point_and_bad_input():
    assert diameter(np.ones((1, 3))) == 0.0
    with pytest.raises(ValueError, match="NaN"):
        diameter(np.array([[0.0, 0.0, np.nan], [1.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        diameter(np.zeros((4, 2)))


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip_keeps_vertices_faces_colours(tmp_path, binary):
    m = _sphere(33.3, 2)
    m = Mesh(m.vertices * np.pi, m.faces, m.vertex_colors, name="s")  # non-round coordinates
    save_mesh(m, tmp_path / "s.ply", binary=binary)
    r = load_mesh(tmp_path / "s.ply")
    np.testing.assert_array_equal(r.vertices, m.vertices)
    np.testing.assert_array_equal(r.faces, m.faces)
    np.testing.assert_array_equal(r.vertex_colors, m.vertex_colors)
    assert r.uv is None and r.texture is None and r.name == "s"


def test_ply_round_trip_with_texture(tmp_path):
    s = _sphere(20.0, 2)
    rng = np.random.default_rng(3)
    m = Mesh(s.vertices, s.faces, s.vertex_colors, uv=rng.random((len(s.vertices), 2)),
             texture=rng.integers(0, 256, (12, 20, 3)), name="t")
    save_mesh(m, tmp_path / "t.ply")
    assert (tmp_path / "t.png").is_file()
    r = load_mesh(tmp_path / "t.ply")
    np.testing.assert_array_equal(r.vertices, m.vertices)
    np.testing.assert_array_equal(r.faces, m.faces)
    np.testing.assert_array_equal(r.uv, m.uv)
    np.testing.assert_array_equal(r.texture, m.texture)
    np.testing.assert_array_equal(r.vertex_colors, m.vertex_colors)


def test_textured_obj_keeps_uv_and_texture(tmp_path):
    from PIL import Image

    tm = trimesh.creation.icosphere(1, radius=10.0)
    rng = np.random.default_rng(5)
    uv = rng.random((len(tm.vertices), 2))
    image = rng.integers(0, 256, (8, 8, 3)).astype(np.uint8)
    tm.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(image))
    tm.export(tmp_path / "t.obj")
    m = load_mesh(tmp_path / "t.obj")
    np.testing.assert_array_equal(m.texture, image)
    d, idx = cKDTree(tm.vertices).query(m.vertices)
    assert d.max() < 1e-6
    np.testing.assert_allclose(m.uv, uv[idx], atol=1e-6)


def test_obj_and_stl_load_with_scale(tmp_path):
    tm = trimesh.creation.box(extents=(0.1, 0.2, 0.3))  # metres
    tm.export(tmp_path / "b.stl")
    tm.visual.vertex_colors = np.tile([10, 200, 30, 255], (8, 1))
    tm.export(tmp_path / "b.obj")
    stl = load_mesh(tmp_path / "b.stl", scale=1000.0)
    assert len(stl.vertices) == 8 and len(stl.faces) == 12  # STL corners merged
    np.testing.assert_allclose(stl.vertices.max(axis=0) - stl.vertices.min(axis=0), [100, 200, 300], atol=1e-9)
    obj = load_mesh(tmp_path / "b.obj", scale=1000.0)
    np.testing.assert_allclose(np.sort(obj.vertices, axis=0), np.sort(tm.vertices * 1000, axis=0), atol=1e-6)
    np.testing.assert_array_equal(obj.vertex_colors, np.tile([10, 200, 30], (len(obj.vertices), 1)))
    assert diameter(obj.vertices) == pytest.approx(1000 * np.sqrt(0.1**2 + 0.2**2 + 0.3**2), rel=1e-6)


def test_centred_puts_bbox_centre_at_origin():
    m = _box((30, 50, 70), centre=(12.0, -7.5, 300.0))
    c, offset = centred(m)
    np.testing.assert_allclose(offset, [12.0, -7.5, 300.0], atol=1e-12)
    np.testing.assert_allclose(c.vertices.min(axis=0) + c.vertices.max(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(c.vertices, m.vertices - offset)
    np.testing.assert_array_equal(c.vertex_colors, m.vertex_colors)


def test_model_info_of_a_box():
    info = compute_model_info(_box((30, 50, 70), centre=(5.0, 0.0, 0.0)))
    assert info.diameter == pytest.approx(np.sqrt(30**2 + 50**2 + 70**2))
    np.testing.assert_allclose(info.min_xyz, [-10, -25, -35])
    np.testing.assert_allclose(info.size_xyz, [30, 50, 70])
    assert not info.is_symmetric


def test_model_info_symmetry_validation():
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    info = compute_model_info(_box(), [flip.reshape(-1)], [{"axis": [0, 0, 2], "offset": [0, 0, 0]}])
    np.testing.assert_array_equal(info.symmetries_discrete[0], flip)
    np.testing.assert_array_equal(info.symmetries_continuous[0].axis, [0, 0, 1])
    with pytest.raises(ValueError, match=r"symmetries_discrete\[0\]"):
        compute_model_info(_box(), [np.diag([2.0, 1.0, 1.0, 1.0])])
    with pytest.raises(ValueError, match=r"symmetries_discrete\[0\]: .*det = -1"):
        compute_model_info(_box(), [np.diag([-1.0, 1.0, 1.0, 1.0])])  # a reflection
    with pytest.raises(ValueError, match=r"symmetries_discrete\[0\]: .*bottom row"):
        compute_model_info(_box(), [np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]])])
    near = np.diag([1.0, -1.0, -1.0, 1.0])
    near[:3, :3] += 2e-5  # R as a file with 5 decimals may hold it
    rounded = compute_model_info(_box(), [near])
    assert len(rounded.symmetries_discrete) == 1
    with pytest.raises(ValueError, match=r"symmetries_continuous\[0\]"):
        compute_model_info(_box(), (), [{"axis": [0, 0, 0], "offset": [0, 0, 0]}])


def test_models_dir_round_trip(tmp_path):
    box, _ = centred(_box())
    sphere = _sphere(25.0, 2)
    infos = {3: compute_model_info(box, [np.diag([1.0, -1.0, -1.0, 1.0])]), 7: compute_model_info(sphere)}
    save_models_dir(tmp_path, {3: box, 7: sphere}, infos)
    names = sorted(p.name for p in tmp_path.iterdir() if p.name != ".hccepose-owned")
    assert names == ["models_info.json", "obj_000003.ply", "obj_000007.ply"]
    meshes, loaded = load_models_dir(tmp_path)
    assert sorted(meshes) == [3, 7] and sorted(loaded) == [3, 7]
    np.testing.assert_array_equal(meshes[3].vertices, box.vertices)
    np.testing.assert_array_equal(meshes[7].vertex_colors, sphere.vertex_colors)
    assert loaded[3].diameter == pytest.approx(infos[3].diameter)
    np.testing.assert_allclose(loaded[3].symmetries_discrete[0], np.diag([1.0, -1.0, -1.0, 1.0]))


def test_models_dir_without_info_computes_it(tmp_path, caplog):
    save_models_dir(tmp_path, {1: _box()})
    (tmp_path / "models_info.json").unlink()
    with caplog.at_level(logging.WARNING):
        _, infos = load_models_dir(tmp_path)
    assert "models_info.json" in caplog.text
    assert infos[1].diameter == pytest.approx(np.sqrt(30**2 + 50**2 + 70**2))
    assert not infos[1].is_symmetric


def test_models_dir_info_without_file_names_the_id(tmp_path):
    save_models_dir(tmp_path, {1: _box(), 2: _sphere()})
    (tmp_path / "obj_000002.ply").unlink()
    with pytest.raises(MeshError, match=r"\[2\].*obj_000002\.ply"):
        load_models_dir(tmp_path)
    with pytest.raises(FileNotFoundError, match="nowhere"):
        load_models_dir(tmp_path / "nowhere")


def test_write_models_dir_writes_bop_keys(tmp_path):
    save_models_dir(tmp_path, {1: _box()})
    entry = json.loads((tmp_path / "models_info.json").read_text())["1"]
    assert {"diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"} <= set(entry)


def test_clear_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.ply"):
        load_mesh(tmp_path / "missing.ply")
    (tmp_path / "m.fbx").write_text("x")
    with pytest.raises(MeshError, match=r"m\.fbx.*unsupported"):
        load_mesh(tmp_path / "m.fbx")
    trimesh.PointCloud(np.random.default_rng(0).random((20, 3))).export(tmp_path / "cloud.ply")
    with pytest.raises(MeshError, match=r"cloud\.ply.*no triangle faces"):
        load_mesh(tmp_path / "cloud.ply")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 nan 0\nf 1 2 3\n")
    with pytest.raises(MeshError, match=r"nan\.obj.*NaN"):
        load_mesh(tmp_path / "nan.obj")
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(MeshError, match=r"bad\.ply"):
        load_mesh(tmp_path / "bad.ply")
    with pytest.raises(MeshError, match="scale"):
        load_mesh(tmp_path / "cloud.ply", scale=0.0)
    with pytest.raises(MeshError, match="PLY only"):
        save_mesh(_box(), tmp_path / "x.obj")


def test_mesh_record_rejects_bad_arrays():
    with pytest.raises(ValueError, match="face"):
        Mesh(np.zeros((3, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="NaN"):
        Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]]), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="texture"):
        Mesh(np.eye(3), np.array([[0, 1, 2]]), uv=np.zeros((3, 2)), texture=np.zeros((4, 4)))


def test_shift_symmetries_follow_centring_and_scale():
    """A box centred at c is symmetric under a half turn about the z axis through c: (Rz, c - Rz c) with a
    non-zero translation in mm; after scaling and centring the same symmetry has no translation."""
    c = np.array([10.0, 20.0, 30.0])
    box = _box((30, 50, 70), centre=c)
    Rz = np.diag([-1.0, -1.0, 1.0])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rz, c - Rz @ c
    assert symmetry_error(box.vertices, T) < 1e-12 and np.abs(T[:3, 3]).max() == 40.0
    assert symmetry_error(box.vertices, np.diag([1.0, -1.0, -1.0, 1.0])) > 10.0
    scaled = Mesh(box.vertices * 2.0, box.faces)
    moved, offset = centred(scaled)
    disc, cont = shift_symmetries([T], [{"axis": [0, 0, 1], "offset": c}], offset, scale=2.0)
    np.testing.assert_allclose(disc[0], np.diag([-1.0, -1.0, 1.0, 1.0]), atol=1e-12)
    np.testing.assert_allclose(cont[0].offset, 0.0, atol=1e-12)
    # and back: the centred symmetry moved to an off-centre copy maps that copy onto itself
    back, _ = shift_symmetries(disc, (), -np.array([5.0, -7.0, 1.0]))
    assert symmetry_error(moved.vertices + [5.0, -7.0, 1.0], back[0]) < 1e-12
