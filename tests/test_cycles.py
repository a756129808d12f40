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


# --- synth --renderer cycles: scenes after BOP's PBR recipe (synth.pbr_scene) ---

SW, SH = 96, 72


def _split_settings(out, renderer: str, **kw):
    from hccepose.synth.generate import SynthConfig
    from hccepose.synth.objects import DEFAULT_OBJECT

    base = dict(out=out, split="test", objects=(DEFAULT_OBJECT,), scenes=1, images_per_scene=2, seed=5, width=SW,
                height=SH, targets_per_scene=(3, 3), distractors=2, renderer=renderer, samples=1, progress=False)
    return SynthConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def cycles_split(tmp_path_factory):
    from hccepose.synth.generate import generate_split

    out = tmp_path_factory.mktemp("cycles") / "ds"
    generate_split(_split_settings(out, "cycles"))
    return out


def test_cycles_without_bpy_is_a_config_error_naming_the_extra_and_writes_nothing(tmp_path, monkeypatch):
    import hccepose.synth.generate as gen
    from hccepose.core.errors import ConfigError, RunError

    def missing():
        raise RunError('install the extra with pip install -e ".[pbr]"')

    monkeypatch.setattr(gen, "require_bpy", missing)
    with pytest.raises(ConfigError, match=r"\[pbr\]") as err:
        gen.generate_split(_split_settings(tmp_path / "ds", "cycles"))
    assert err.value.field == "renderer"
    assert not (tmp_path / "ds").exists()


def test_cycles_and_video_together_are_refused(tmp_path):
    from hccepose.core.errors import ConfigError

    with pytest.raises(ConfigError) as err:
        _split_settings(tmp_path, "cycles", video=True)
    assert err.value.field == "renderer"


def _tree(root):
    """Relative file names and, for JSON files, their keys (top level and one level down)."""
    import json

    names, keys = set(), {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            rel = str(p.relative_to(root))
            names.add(rel)
            if p.suffix == ".json" and p.parent.name != "models" and p.parent.name != "models_eval":
                data = json.loads(p.read_text())
                inner = data if isinstance(data, dict) else {}
                keys[rel] = sorted(data) if isinstance(data, dict) else [sorted(x) for x in data]
                for v in inner.values():
                    if isinstance(v, list) and v and isinstance(v[0], dict):
                        keys[rel + "/inner"] = sorted(v[0])
                    elif isinstance(v, dict):
                        keys[rel + "/inner"] = sorted(v)
    return names, keys


@needs_bpy
def test_a_cycles_split_has_the_files_and_keys_of_a_raster_split(cycles_split, tmp_path):
    from hccepose.synth.generate import generate_split

    generate_split(_split_settings(tmp_path / "ds", "raster"))
    names_c, keys_c = _tree(cycles_split)
    names_r, keys_r = _tree(tmp_path / "ds")
    assert {n for n in names_c if not n.startswith("models")} == {n for n in names_r if not n.startswith("models")}
    assert "test/000000/rgb/000001.png" in names_c and "test/synth.json" in names_c
    assert "test/000000/mask_visib/000001_000002.png" in names_c
    assert keys_c.keys() == keys_r.keys()
    for k in keys_c:
        if "owned" not in k and "marker" not in k:  # the split's marker records the settings that differ
            assert keys_c[k] == keys_r[k], k


def _world_poses(split):
    from hccepose.bop import load_scene_camera, load_scene_gt

    scene = split / "test" / "000000"
    cams, gts = load_scene_camera(scene / "scene_camera.json"), load_scene_gt(scene / "scene_gt.json")
    out = {}
    for im_id, insts in gts.items():
        c = cams[im_id]
        out[im_id] = [(g.obj_id, c.R_w2c.T @ g.R, c.R_w2c.T @ (g.t - c.t_w2c)) for g in insts]
    return out


@needs_bpy
def test_dropped_objects_rest_inside_the_box_without_interpenetrating(cycles_split):
    from scipy.spatial import ConvexHull

    from hccepose.synth.objects import DEFAULT_OBJECT, builtin_object
    from hccepose.synth.pbr_scene import PbrParams

    mesh, info = builtin_object(DEFAULT_OBJECT)
    half = PbrParams().room_half * info.diameter
    poses = _world_poses(cycles_split)
    first = poses[0]
    for insts in poses.values():  # every camera sees the same world
        for (_, R0, t0), (_, R, t) in zip(first, insts):
            assert np.allclose(R0, R, atol=1e-5) and np.allclose(t0, t, atol=1e-2)
    posed = [mesh.vertices @ R.T + t for _, R, t in first]
    assert len(posed) == 3
    for X in posed:
        assert X[:, 2].min() > -1.0 and X[:, 2].min() < 5.0  # on the floor (z = 0), within the margin
        assert np.abs(X[:, :2]).max() < half
    for a in range(len(posed)):  # Bullet's convex hull shapes: no point of one inside another's hull
        for b in range(len(posed)):
            if a != b:
                eq = ConvexHull(posed[b]).equations
                dist = (posed[a] @ eq[:, :3].T + eq[:, 3]).max(axis=1)  # > 0 outside the hull
                assert dist.min() > -2.0, (a, b, dist.min())


@needs_bpy
def test_the_same_seed_gives_the_same_scene_gt(cycles_split, tmp_path):
    from hccepose.synth.generate import generate_split

    generate_split(_split_settings(tmp_path / "ds", "cycles"))
    for name in ("scene_gt.json", "scene_camera.json", "rgb/000001.png"):
        a = (cycles_split / "test" / "000000" / name).read_bytes()
        assert a == (tmp_path / "ds" / "test" / "000000" / name).read_bytes(), name
    generate_split(_split_settings(tmp_path / "other", "cycles", seed=6))
    assert (tmp_path / "other" / "test" / "000000" / "scene_gt.json").read_bytes() != \
        (cycles_split / "test" / "000000" / "scene_gt.json").read_bytes()


@needs_bpy
def test_the_index_pass_of_the_written_scene_agrees_with_mask_visib(cycles_split):
    import cv2

    from hccepose.bop import mask_filename
    from hccepose.synth.cycles import CyclesSettings
    from hccepose.synth.generate import camera_matrix, load_objects
    from hccepose.synth.pbr_scene import PbrParams, pbr_view, render_pbr, sample_pbr_camera, sample_pbr_scene
    from hccepose.synth.scene import LayoutParams
    from hccepose.synth.textures import TextureSource

    cfg = _split_settings(cycles_split, "cycles")  # the scene again from its seed, as synth draws it
    meshes, infos, ids = load_objects(cfg)
    K = camera_matrix(cfg)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0]))
    layout = LayoutParams(targets_per_scene=(3, 3), distractors=2)
    scene = sample_pbr_scene(rng, meshes, {i: infos[i].diameter for i in ids}, ids, layout, PbrParams(),
                             TextureSource())
    view = None
    while view is None:
        cam = sample_pbr_camera(rng, scene, K[1, 1], SH, layout, PbrParams())
        view = None if cam is None else pbr_view(scene, cam, K, SW, SH, 5.0, cfg.min_visib, 4 * SW * SH)
    img = render_pbr(scene, cam, K, SW, SH, CyclesSettings(samples=1, seed=int(rng.integers(2**31))))
    written = cv2.imread(str(cycles_split / "test" / "000000" / "rgb" / "000000.png"))[:, :, ::-1]
    assert np.array_equal(img.rgb, written)
    checked = 0
    for k in range(len(scene.targets)):
        visib = cv2.imread(str(cycles_split / "test" / "000000" / "mask_visib" / mask_filename(0, k)), 0) > 0
        ours = img.index == k + 1
        if visib.sum() >= 100:
            assert (ours & visib).sum() / (ours | visib).sum() >= 0.98
            checked += 1
    assert checked >= 1
