"""Cycles (the optional extra pbr) against our exact rasteriser: the object-index pass equals the exact visible
masks and Cycles' depth the exact depth for the OpenCV camera K (fx != fy, off-centre principal point), a seed
gives the same image twice, and the camera conversion and EXR reader on analytic cases."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import trimesh

from hccepose.mesh import Mesh
from hccepose.synth.annotate import annotate_image
from hccepose.synth.cycles import CyclesSettings, PointLight, PosedObject, blender_camera, render_cycles
from hccepose.synth.generate import default_camera
from hccepose.synth.scene import look_at

HAS_BPY = importlib.util.find_spec("bpy") is not None
needs_bpy = pytest.mark.skipif(not HAS_BPY, reason="bpy (Blender as a module, the pbr extra) is not installed")
W, H = 160, 120


def test_blender_camera_of_a_centred_square_pixel_k():
    K = np.array([[200.0, 0, (W - 1) / 2], [0, 200.0, (H - 1) / 2], [0, 0, 1]])
    c = blender_camera(K, W, H)
    assert c.lens == pytest.approx(200.0 * 36.0 / W)
    assert (c.shift_x, c.shift_y, c.pixel_aspect_x, c.pixel_aspect_y) == (0.0, 0.0, 1.0, 1.0)
    c = blender_camera(np.array([[200.0, 0, (W - 1) / 2 + 8], [0, 250.0, (H - 1) / 2 - 4], [0, 0, 1]]), W, H)
    assert c.shift_x == pytest.approx(-8 / W) and c.shift_y == pytest.approx(-4 / W * 200 / 250)
    assert (c.pixel_aspect_x, c.pixel_aspect_y) == (1.25, 1.0)


def _scene():
    box = trimesh.creation.box((60.0, 40.0, 25.0)).subdivide()
    v = np.asarray(box.vertices)
    m1 = Mesh(v, box.faces, vertex_colors=((v - v.min(0)) / np.ptp(v, 0) * 255).astype(np.uint8))
    cyl = trimesh.creation.cylinder(radius=20.0, height=70.0, sections=32)
    m2 = Mesh(cyl.vertices, cyl.faces, vertex_colors=np.full(cyl.vertices.shape, 150, np.uint8))
    plane = trimesh.creation.box((400.0, 400.0, 1.0))
    m3 = Mesh(plane.vertices, plane.faces, vertex_colors=np.full(plane.vertices.shape, 90, np.uint8))
    R1, _ = look_at(np.array([1.0, 2.0, 3.0]), np.zeros(3))
    R2, _ = look_at(np.array([-3.0, 1.0, 1.0]), np.zeros(3))
    R3, _ = look_at(np.array([0.0, 0.3, 1.0]), np.zeros(3))
    return [PosedObject(m1, R1, np.array([-10.0, 5.0, 250.0]), 1, roughness=0.3),
            PosedObject(m2, R2, np.array([25.0, -5.0, 270.0]), 2, specular=0.8),  # overlaps the box
            PosedObject(m3, R3, np.array([0.0, 0.0, 420.0]), 0)]  # a background wall, no index


@pytest.fixture(scope="module")
def rendered():
    objs = _scene()
    settings = CyclesSettings(samples=2, threads=2, seed=3)
    K = default_camera(W, H)  # fx != fy, principal point off the centre
    return objs, K, render_cycles(objs, K, W, H, [PointLight(np.array([0.0, -200.0, 0.0]), 10.0)], settings)


def _inner(mask: np.ndarray) -> np.ndarray:
    """The mask less its one-pixel border (anti-aliased edges aside)."""
    m = mask.copy()
    m[1:] &= mask[:-1]
    m[:-1] &= mask[1:]
    m[:, 1:] &= mask[:, :-1]
    m[:, :-1] &= mask[:, 1:]
    return m


@needs_bpy
def test_index_pass_and_depth_equal_the_exact_rasteriser(rendered):
    objs, K, img = rendered
    targets = [(o.mesh, o.R, o.t) for o in objs if o.pass_index]
    ann = annotate_image(targets, [(o.mesh, o.R, o.t) for o in objs if not o.pass_index], K, W, H)
    assert ann.infos[0].visib_fract < 0.99 or ann.infos[1].visib_fract < 0.99  # the objects occlude each other
    for k, exact in enumerate(ann.masks_visib):
        ours = img.index == k + 1
        assert exact.sum() > 300
        assert (ours & exact).sum() / (ours | exact).sum() >= 0.98
        assert ours[_inner(exact)].all()
    both = (img.depth > 0) & (ann.depth > 0)
    assert both.sum() > 0.9 * (ann.depth > 0).sum()
    assert np.median(np.abs(img.depth - ann.depth)[both]) < 0.05  # mm
    inner = _inner(ann.depth > 0) & _inner(img.depth > 0)
    edges = np.abs(np.diff(ann.depth, axis=0, prepend=0)) + np.abs(np.diff(ann.depth, axis=1, prepend=0))
    smooth = inner & (edges < 5.0)
    assert np.abs(img.depth - ann.depth)[smooth].max() < 1.0


@needs_bpy
def test_a_seed_gives_the_same_image_and_another_seed_noise_differs(rendered):
    objs, K, img = rendered
    lights = [PointLight(np.array([0.0, -200.0, 0.0]), 10.0)]
    again = render_cycles(objs, K, W, H, lights, CyclesSettings(samples=2, threads=2, seed=3))
    assert np.array_equal(again.rgb, img.rgb)
    other = render_cycles(objs, K, W, H, lights, CyclesSettings(samples=2, threads=2, seed=4, denoise=False))
    assert not np.array_equal(other.rgb, img.rgb)
    assert img.rgb[img.index == 1].mean() > 20  # lit, not black
