"""hccepose.synth.objects: built-in meshes are closed, coloured, centred, LINEMOD-sized, and their models_info
symmetries are exact (vertices and colours map onto themselves); the asymmetric one has none. Also the
``hccepose models`` command."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from hccepose.bop.models_dir import load_models_dir, save_models_dir
from hccepose.cli import main
from hccepose.mesh import compute_model_info, diameter, shift_symmetries
from hccepose.synth.objects import (
    BUILTIN_OBJECTS,
    DEFAULT_OBJECT,
    box_mesh,
    builtin_object,
    cylinder_mesh,
    lathe_mesh,
    sphere_mesh,
)


def _rot(axis, deg) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.deg2rad(deg) * np.asarray(axis, dtype=float)).as_matrix()


def _map_error(mesh, R, t=(0.0, 0.0, 0.0)) -> tuple[float, int]:
    """(largest vertex distance, largest colour difference) between the transformed vertices and their
    nearest original vertices."""
    moved = mesh.vertices @ R.T + t
    d, idx = cKDTree(mesh.vertices).query(moved)
    colour = np.abs(mesh.vertex_colors[idx].astype(int) - mesh.vertex_colors.astype(int)).max()
    return float(d.max()), int(colour)


@pytest.fixture(scope="module")
def objects():
    return {name: builtin_object(name) for name in BUILTIN_OBJECTS}


def test_builtin_set_has_each_kind(objects):
    assert DEFAULT_OBJECT in objects and not objects[DEFAULT_OBJECT][1].is_symmetric
    kinds = {("c" if i.symmetries_continuous else "d" if i.symmetries_discrete else "a") for _, i in objects.values()}
    assert kinds == {"a", "d", "c"}


@pytest.mark.parametrize("name", sorted(BUILTIN_OBJECTS))
def test_builtin_is_closed_coloured_centred(objects, name):
    mesh, info = objects[name]
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    assert tm.is_watertight and tm.is_winding_consistent
    assert all(part.volume > 0 for part in tm.split(only_watertight=False))  # every part wound outward
    assert mesh.vertex_colors is not None and mesh.vertex_colors.shape == mesh.vertices.shape
    assert len(np.unique(mesh.vertex_colors, axis=0)) > 3
    np.testing.assert_allclose(mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0), 0.0, atol=1e-9)
    assert len(mesh.faces) <= 5000
    assert 80.0 <= info.diameter <= 200.0
    assert info.diameter == pytest.approx(diameter(mesh.vertices))
    np.testing.assert_allclose(info.min_xyz, mesh.vertices.min(axis=0))
    np.testing.assert_allclose(info.size_xyz, np.ptp(mesh.vertices, axis=0))


@pytest.mark.parametrize("name", sorted(BUILTIN_OBJECTS))
def test_discrete_symmetries_map_vertices_and_colours_onto_themselves(objects, name):
    mesh, info = objects[name]
    for T in info.symmetries_discrete:
        assert not np.allclose(T, np.eye(4))
        dist, colour = _map_error(mesh, T[:3, :3], T[:3, 3])
        assert dist < 1e-9 and colour == 0


@pytest.mark.parametrize("name", sorted(BUILTIN_OBJECTS))
def test_continuous_symmetries_map_vertices_and_colours_onto_themselves(objects, name):
    mesh, info = objects[name]
    for sym in info.symmetries_continuous:
        np.testing.assert_allclose(sym.axis, [0, 0, 1])
        np.testing.assert_allclose(sym.offset, [0, 0, 0])
        for deg in (360 / 64, 90, 135):  # the lathe meshes have 64 segments
            R = _rot(sym.axis, deg)
            dist, colour = _map_error(mesh, R, sym.offset - R @ sym.offset)
            assert dist < 1e-9 and colour == 0
        # any angle: colours depend on (r, z) only, vertices stay on their rings
        R = _rot(sym.axis, 17.0)
        moved = mesh.vertices @ R.T
        np.testing.assert_allclose(np.linalg.norm(moved[:, :2], axis=1), np.linalg.norm(mesh.vertices[:, :2], axis=1))


def test_block_has_only_its_symmetry_and_can_its_flip(objects):
    block, _ = objects["block"]
    for axis in ([1, 0, 0], [0, 1, 0]):
        assert _map_error(block, _rot(axis, 180))[0] > 5.0
    can, _ = objects["can"]
    assert _map_error(can, _rot([0, 1, 0], 180))[0] < 1e-9  # a can flips about any horizontal axis
    cup, info = objects["cup"]
    assert not info.symmetries_discrete and _map_error(cup, _rot([1, 0, 0], 180))[0] > 5.0


def test_asymmetric_object_has_no_nontrivial_symmetry(objects):
    mesh, info = objects[DEFAULT_OBJECT]
    assert not info.is_symmetric
    rotations = [_rot(a, d) for a in np.eye(3) for d in (90, 180, 270)]
    rotations += [_rot(np.array(a) / np.linalg.norm(a), 180) for a in ([1, 1, 0], [1, 0, 1], [0, 1, 1], [1, -1, 0])]
    for R in rotations:
        assert _map_error(mesh, R)[0] > 5.0


def test_builtin_returns_fresh_arrays_and_rejects_unknown():
    a, _ = builtin_object("drill")
    a.vertices[:] = 0
    b, _ = builtin_object("drill")
    assert np.ptp(b.vertices) > 0
    with pytest.raises(ValueError, match="unknown built-in object 'nope'"):
        builtin_object("nope")


def test_shape_helpers_are_closed_with_known_geometry():
    box = box_mesh((20, 40, 60), color=(1, 2, 3))
    tm = trimesh.Trimesh(box.vertices, box.faces, process=False)
    assert tm.is_watertight and tm.volume == pytest.approx(20 * 40 * 60)
    np.testing.assert_array_equal(np.unique(box.vertex_colors, axis=0), [[1, 2, 3]])
    sphere = sphere_mesh(30.0, centre=(1, 2, 3))
    np.testing.assert_allclose(np.linalg.norm(sphere.vertices - [1, 2, 3], axis=1), 30.0)
    cyl = cylinder_mesh(10.0, 50.0, segments=64)
    tm = trimesh.Trimesh(cyl.vertices, cyl.faces, process=False)
    assert tm.is_watertight and tm.volume == pytest.approx(0.5 * 64 * 100 * np.sin(2 * np.pi / 64) * 50)
    with pytest.raises(ValueError, match="axis"):
        lathe_mesh(np.array([[1.0, 0.0], [2.0, 1.0], [0.0, 2.0]]))


def test_models_command_writes_builtin_and_mesh_files(tmp_path, capsys):
    assert main(["models", "--list-builtin"]) == 0
    listing = capsys.readouterr().out
    assert f"{len(BUILTIN_OBJECTS)} built-in objects" in listing
    assert all(name in listing for name in BUILTIN_OBJECTS)

    first = tmp_path / "first"
    assert main(["models", "--builtin", "drill", "can", "--out", str(first)]) == 0
    meshes, infos = load_models_dir(first)
    assert sorted(meshes) == [1, 2] and infos[2].symmetries_continuous and infos[2].symmetries_discrete

    # mesh files: a shifted box in metres, centred and scaled to mm
    tm = trimesh.creation.box(extents=(0.03, 0.05, 0.07))
    tm.apply_translation((0.2, 0.0, 0.5))
    tm.export(tmp_path / "part.stl")
    out = tmp_path / "models"
    assert main(["models", "--meshes", str(tmp_path / "part.stl"), "--builtin", "block", "--scale", "1000",
                 "--ids", "5", "9", "--out", str(out)]) == 0
    meshes, infos = load_models_dir(out)
    assert sorted(meshes) == [5, 9]
    np.testing.assert_allclose(infos[5].min_xyz, [-15, -25, -35], atol=1e-4)  # STL is float32
    assert infos[5].diameter == pytest.approx(np.sqrt(30**2 + 50**2 + 70**2), rel=1e-6)
    assert len(infos[9].symmetries_discrete) == 1

    # a BOP models/ folder as input: symmetries carried over from its models_info.json, moved with centring
    src = tmp_path / "src"
    block, info = builtin_object("block")
    shift = np.array([10.0, 20.0, 30.0])
    disc, _ = shift_symmetries(info.symmetries_discrete, (), -shift)
    save_models_dir(src, {4: block.transformed(np.eye(3), shift)},
                     {4: compute_model_info(block.transformed(np.eye(3), shift), disc)})
    assert main(["models", "--meshes", str(src), "--out", str(tmp_path / "dst")]) == 0
    meshes, infos = load_models_dir(tmp_path / "dst")
    np.testing.assert_allclose(infos[4].symmetries_discrete[0], info.symmetries_discrete[0], atol=1e-9)
    np.testing.assert_allclose(meshes[4].vertices, block.vertices, atol=1e-9)

    assert main(["models", "--meshes", str(tmp_path / "missing.ply"), "--out", str(out)]) == 2
    assert "missing.ply" in capsys.readouterr().err
    assert main(["models", "--builtin", "drill", "--ids", "1", "2", "--out", str(out)]) == 2


def test_bop_expansion_of_builtin_symmetries(objects):
    """With BOP's sampling (step 0.01: 315 rotations per continuous symmetry) every transform keeps each
    vertex on the surface of revolution (same radius and height, up to the flip) and the drill has one."""
    from hccepose.core.geometry import symmetry_transforms

    counts = {name: len(symmetry_transforms(info)) for name, (_, info) in objects.items()}
    assert counts == {"drill": 1, "block": 2, "cup": 315, "can": 630}
    mesh, info = objects["can"]
    v = mesh.vertices
    for R, t in symmetry_transforms(info)[::37]:
        w = v @ R.T + t
        np.testing.assert_allclose(np.linalg.norm(w[:, :2], axis=1), np.linalg.norm(v[:, :2], axis=1), atol=1e-9)
        np.testing.assert_allclose(np.abs(w[:, 2]), np.abs(v[:, 2]), atol=1e-9)
