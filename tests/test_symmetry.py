"""Symmetries found from the mesh: exactly the known group on shapes whose symmetry is known analytically,
on the built-in objects, and the same group after re-meshing, moving and noise."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from hccepose.core.geometry import rotation_about_axis
from hccepose.mesh import Mesh
from hccepose.symmetry import detect_symmetries
from hccepose.synth.objects import BUILTIN_OBJECTS, builtin_object


def _mesh(tm: trimesh.Trimesh, name: str) -> Mesh:
    return Mesh(np.asarray(tm.vertices), np.asarray(tm.faces), name=name)


def _box(subdivisions: int = 0) -> Mesh:
    tm = trimesh.creation.box(extents=(100.0, 60.0, 40.0))
    for _ in range(subdivisions):
        tm = tm.subdivide()
    return _mesh(tm, "box")


def _same_rotation_set(found: list[np.ndarray], expected: list[np.ndarray], atol: float = 0.02) -> bool:
    """Whether two lists of 3x3 rotations (or 4x4 transforms) hold the same rotations, each once."""
    found = [np.asarray(T)[:3, :3] for T in found]
    if len(found) != len(expected):
        return False
    return all(sum(np.abs(F - E).max() < atol for F in found) == 1 for E in expected)


def _cyclic(axis, n: int) -> list[np.ndarray]:
    return [rotation_about_axis(axis, 2 * np.pi * k / n) for k in range(1, n)]


def _half_turns(*axes) -> list[np.ndarray]:
    return [rotation_about_axis(a, np.pi) for a in axes]


def _parallel(a, b) -> bool:
    return abs(abs(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b)) - 1.0) < 1e-3


def test_box_has_the_three_half_turns():
    found = detect_symmetries(_box())
    assert not found.continuous
    assert _same_rotation_set(found.discrete, _half_turns((1, 0, 0), (0, 1, 0), (0, 0, 1)))
    assert all(r <= found.tolerance_mm for r in found.discrete_residuals)
    for T in found.discrete:  # about axes through the centre (the origin here)
        assert np.abs(T[:3, 3]).max() < 1e-6 and np.allclose(T[3], [0, 0, 0, 1])


def test_cylinder_is_continuous_about_z_with_a_flip():
    found = detect_symmetries(_mesh(trimesh.creation.cylinder(radius=30, height=80, sections=64), "cylinder"))
    assert len(found.continuous) == 1 and _parallel(found.continuous[0].axis, (0, 0, 1))
    assert np.abs(found.continuous[0].offset).max() < 1e-6
    assert len(found.discrete) == 1
    R = found.discrete[0][:3, :3]
    assert np.isclose(np.trace(R), -1.0, atol=1e-6)  # a half turn ...
    axis = np.linalg.eigh(R + R.T)[1][:, -1]
    assert abs(axis[2]) < 1e-6  # ... about an axis perpendicular to z


def test_cone_is_continuous_about_z_without_a_flip():
    found = detect_symmetries(_mesh(trimesh.creation.cone(radius=30, height=80, sections=64), "cone"))
    assert len(found.continuous) == 1 and _parallel(found.continuous[0].axis, (0, 0, 1))
    assert found.discrete == []
    # the axis passes through the apex and the base centre (x = y = 0), wherever the cone sits along z
    assert np.abs(found.continuous[0].offset[:2]).max() < 1e-6


def test_hexagonal_prism_has_the_dihedral_group_of_order_12():
    found = detect_symmetries(_mesh(trimesh.creation.cylinder(radius=30, height=80, sections=6), "hex"))
    assert not found.continuous
    # trimesh puts the hexagon's corners at angles 2 pi k / 6; the flips are about the corner and edge directions
    flips = _half_turns(*[(np.cos(np.pi * k / 6), np.sin(np.pi * k / 6), 0.0) for k in range(6)])
    assert _same_rotation_set(found.discrete, _cyclic((0, 0, 1), 6) + flips)


def test_hexagonal_pyramid_is_6_fold_only():
    found = detect_symmetries(_mesh(trimesh.creation.cone(radius=30, height=90, sections=6), "pyramid"))
    assert not found.continuous
    assert _same_rotation_set(found.discrete, _cyclic((0, 0, 1), 6))


def test_cube_has_the_24_rotations_of_the_octahedral_group():
    found = detect_symmetries(_mesh(trimesh.creation.box(extents=(50, 50, 50)), "cube"))  # equal moments
    faces = [R for a in np.eye(3) for R in _cyclic(a, 4)]  # 9
    corners = [R for a in ((1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1)) for R in _cyclic(a, 3)]  # 8
    edges = _half_turns((1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1), (0, 1, -1))  # 6
    assert not found.continuous and _same_rotation_set(found.discrete, faces + corners + edges)


def test_equal_moments_with_a_continuous_axis_and_a_sphere():
    # r = 30, h = 50.05: the cylinder's three surface moments are equal, so its axis comes from the sphere search
    found = detect_symmetries(_mesh(trimesh.creation.cylinder(radius=30, height=50.05, sections=64), "iso"))
    assert len(found.continuous) == 1 and _parallel(found.continuous[0].axis, (0, 0, 1))
    assert abs(np.dot(found.continuous[0].axis, (0, 0, 1))) > 0.9999 and len(found.discrete) == 1
    sphere = detect_symmetries(_mesh(trimesh.creation.icosphere(3, radius=40), "sphere"))
    assert [s.axis.tolist() for s in sphere.continuous] == [[0, 0, 1], [1, 0, 0]] and sphere.discrete == []


def test_a_mesh_without_symmetry():
    tm = trimesh.util.concatenate([trimesh.creation.box(extents=(80, 50, 30)),
                                   trimesh.creation.icosphere(2, radius=12).apply_translation((25, 10, 15)),
                                   trimesh.creation.box(extents=(10, 10, 30)).apply_translation((-30, -15, 20))])
    found = detect_symmetries(_mesh(tm, "none"))
    assert found.discrete == [] and found.continuous == []


@pytest.mark.parametrize("name", list(BUILTIN_OBJECTS))
def test_builtin_objects_get_their_written_symmetries(name):
    mesh, info = builtin_object(name)
    found = detect_symmetries(mesh)
    assert len(found.continuous) == len(info.symmetries_continuous)
    for f, k in zip(found.continuous, info.symmetries_continuous):
        assert _parallel(f.axis, k.axis) and np.allclose(f.offset, k.offset, atol=0.05)
    if info.symmetries_continuous:  # any flip axis perpendicular to the continuous one is the same symmetry
        assert len(found.discrete) == len(info.symmetries_discrete)
    else:
        assert _same_rotation_set(found.discrete, [S[:3, :3] for S in info.symmetries_discrete])
        for f in found.discrete:
            expected = next(S for S in info.symmetries_discrete if np.abs(S[:3, :3] - f[:3, :3]).max() < 0.02)
            assert np.abs(f[:3, 3] - expected[:3, 3]).max() < 0.5  # mm


def test_colour_breaks_a_geometric_symmetry():
    mesh = _box(subdivisions=3)
    x, y, z = mesh.vertices.T
    plain = detect_symmetries(mesh)
    # red on the +x half only: the half turns about y and z move it to -x; the one about x keeps it
    mesh.vertex_colors = np.where((x > 0)[:, None], [220, 30, 30], [30, 30, 220]).astype(np.uint8)
    coloured = detect_symmetries(mesh)
    uncoloured = detect_symmetries(mesh, colour=False)
    assert len(plain.discrete) == 3 and len(uncoloured.discrete) == 3
    assert _same_rotation_set(coloured.discrete, _half_turns((1, 0, 0)))


def test_texture_breaks_a_geometric_symmetry():
    mesh = _box(subdivisions=3)
    x = mesh.vertices[:, 0]
    texture = np.zeros((8, 8, 3), dtype=np.uint8)
    texture[:, :4] = (30, 30, 220)  # u < 0.5: blue
    texture[:, 4:] = (220, 30, 30)  # u >= 0.5: red, on the +x half
    uv = np.column_stack([0.5 + 0.4 * np.sign(x) * (np.abs(x) > 1e-9), np.full(len(x), 0.5)])
    textured = Mesh(mesh.vertices, mesh.faces, uv=uv, texture=texture, name="textured")
    assert _same_rotation_set(detect_symmetries(textured).discrete, _half_turns((1, 0, 0)))


def test_stable_under_remeshing_moving_and_noise():
    rng = np.random.default_rng(0)
    R = rotation_about_axis((1, 2, 3), 0.7)
    t = np.array([12.0, -40.0, 7.0])
    expected = [R @ E @ R.T for E in _cyclic((0, 0, 1), 6)
                + _half_turns(*[(np.cos(np.pi * k / 6), np.sin(np.pi * k / 6), 0.0) for k in range(6)])]
    tm = trimesh.creation.cylinder(radius=30, height=80, sections=6).subdivide().subdivide()
    noisy = np.asarray(tm.vertices) + rng.normal(0.0, 0.1, tm.vertices.shape)  # 0.1 mm on a 100 mm object
    for vertices in (np.asarray(tm.vertices), noisy):
        found = detect_symmetries(Mesh(vertices @ R.T + t, np.asarray(tm.faces), name="hex"))
        assert _same_rotation_set(found.discrete, expected, atol=0.03)
        for T in found.discrete:  # each maps the moved centre onto itself
            assert np.abs(T[:3, :3] @ t + T[:3, 3] - t).max() < 0.5
    box = _box(subdivisions=2)
    box.vertices += rng.normal(0.0, 0.1, box.vertices.shape)
    assert _same_rotation_set(detect_symmetries(box).discrete, _half_turns((1, 0, 0), (0, 1, 0), (0, 0, 1)))
    cyl = trimesh.creation.cylinder(radius=30, height=80, sections=96).subdivide()
    noisy = Mesh(np.asarray(cyl.vertices) @ R.T + t + rng.normal(0.0, 0.1, cyl.vertices.shape), np.asarray(cyl.faces))
    found = detect_symmetries(noisy)
    assert len(found.continuous) == 1 and _parallel(found.continuous[0].axis, R @ [0, 0, 1])
    assert len(found.discrete) == 1
    offset = found.continuous[0].offset  # a point of the moved axis: t + s R z for some s
    assert np.linalg.norm(np.cross(offset - t, R @ [0, 0, 1])) < 0.2


def test_tolerance_decides_near_symmetries():
    # a box with a 1.5 mm bump off-centre on top: symmetric within 5 % of the diameter, not within 0.5 %
    tm = trimesh.util.concatenate([trimesh.creation.box(extents=(100, 60, 40)),
                                   trimesh.creation.box(extents=(4, 4, 3)).apply_translation((30, 10, 20))])
    mesh = _mesh(tm, "bump")
    assert len(detect_symmetries(mesh, tolerance=0.05).discrete) == 3
    assert detect_symmetries(mesh, tolerance=0.005).discrete == []
    with pytest.raises(ValueError, match="tolerance"):
        detect_symmetries(mesh, tolerance=1.5)


def test_cli_models_writes_detected_symmetries_with_residuals(tmp_path):
    from hccepose.bop import load_models_info
    from hccepose.cli import main
    from hccepose.mesh import save_mesh

    save_mesh(_mesh(trimesh.creation.cylinder(radius=30, height=80, sections=64), "cyl"), tmp_path / "cyl.ply")
    save_mesh(_box(), tmp_path / "box.ply")
    out = tmp_path / "models"
    assert main(["models", "--meshes", str(tmp_path / "box.ply"), str(tmp_path / "cyl.ply"), "--out", str(out),
                 "--detect-symmetries", "--symmetry-tolerance", "0.02"]) == 0
    infos = load_models_info(out / "models_info.json")
    raw = json.loads((out / "models_info.json").read_text())
    assert len(infos[1].symmetries_discrete) == 3 and not infos[1].symmetries_continuous  # box.ply sorts first
    assert len(infos[2].symmetries_continuous) == 1 and len(infos[2].symmetries_discrete) == 1
    assert len(raw["1"]["symmetries_discrete_residuals"]) == 3
    assert raw["2"]["symmetry_tolerance_mm"] == pytest.approx(0.02 * infos[2].diameter, rel=1e-4)
    assert main(["models", "--meshes", str(tmp_path / "box.ply"), "--out", str(out),
                 "--symmetry-tolerance", "0.02"]) == 2  # the tolerance without --detect-symmetries


def test_colours_that_rule_out_the_shapes_symmetry_are_named():
    """A box whose vertex colours follow the signs of x and y: the shape's three half turns fit, its colours rule
    every one out, and the description says so; ignoring the colours keeps them."""
    import trimesh

    tm = trimesh.creation.box(extents=(60.0, 40.0, 20.0)).subdivide().subdivide()
    v = np.asarray(tm.vertices, dtype=np.float64)
    colours = np.zeros((len(v), 3), np.uint8)
    colours[:, 0] = np.where(v[:, 0] > 0, 250, 10)
    colours[:, 1] = np.where(v[:, 1] > 0, 250, 10)
    mesh = Mesh(v, np.asarray(tm.faces, dtype=np.int64), vertex_colors=colours, uv=None, texture=None, name="box")
    coloured = detect_symmetries(mesh, 0.01, samples=1500, reference_samples=10000)
    plain = detect_symmetries(mesh, 0.01, samples=1500, reference_samples=10000, colour=False)
    assert len(plain.discrete) == 3 and plain.colour_ruled_out == 0  # the three half turns of a box
    assert coloured.discrete == [] and coloured.continuous == []
    assert coloured.colour_ruled_out >= 3 and "the colours rule out" in coloured.describe()


def test_a_sphere_is_written_as_the_full_rotation_group_and_read_back(tmp_path):
    """An off-centre sphere: described as SO(3) about its centre, written as continuous about z and x through it
    with ``symmetry_group`` beside, read back by hccepose as every rotation about that centre; the estimate
    callback says how long the search may take once the first candidates were slow."""
    from hccepose.bop import load_models_info
    from hccepose.cli import main
    from hccepose.core.geometry import full_rotation
    from hccepose.mesh import save_mesh

    tm = trimesh.creation.icosphere(3, radius=40).apply_translation((12.0, -5.0, 3.0))
    found = detect_symmetries(_mesh(tm, "ball"))
    assert found.full_rotation and "SO(3)" in found.describe() and "[12.0, -5.0, 3.0]" in found.describe()
    save_mesh(_mesh(tm, "ball"), tmp_path / "ball.ply")
    out = tmp_path / "models"
    assert main(["models", "--meshes", str(tmp_path / "ball.ply"), "--out", str(out), "--detect-symmetries"]) == 0
    raw = json.loads((out / "models_info.json").read_text())["1"]
    assert raw["symmetry_group"] == "SO(3)" and [s["axis"] for s in raw["symmetries_continuous"]] == [[0, 0, 1],
                                                                                                     [1, 0, 0]]
    group = full_rotation(load_models_info(out / "models_info.json")[1])
    assert group is not None and np.allclose(group.centre, 0.0, atol=0.05)  # models centres the mesh


def test_the_time_estimate_comes_after_the_first_slow_candidates(monkeypatch):
    import hccepose.symmetry as symmetry

    monkeypatch.setattr(symmetry, "ESTIMATE_SECONDS", 0.0)
    lines: list[str] = []
    detect_symmetries(_box(), samples=500, reference_samples=2000, on_progress=lines.append)
    assert len(lines) == 1 and "3 candidate rotations measured" in lines[0] and "at most about 3" in lines[0]
    monkeypatch.setattr(symmetry, "ESTIMATE_SECONDS", 1e9)
    lines.clear()
    detect_symmetries(_box(), samples=500, reference_samples=2000, on_progress=lines.append)
    assert lines == []  # a quick search says nothing
