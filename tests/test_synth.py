"""Synthetic BOP datasets: exact gt_info on hand-made cases, written files re-read through hccepose.bop and
recounted, determinism (byte-equal files), and clear errors."""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from hccepose.bop import BopDataset, load_test_targets
from hccepose.bop.models_dir import load_models_dir, save_models_dir
from hccepose.cli import main as cli_main
from hccepose.core.geometry import mask_box
from hccepose.mesh import Mesh
from hccepose.render import render_object
from hccepose.synth import SynthConfig, SynthError, generate_split
from hccepose.synth.annotate import annotate_image
from hccepose.synth.scene import LayoutParams, camera_plane, look_at, resting_poses, sample_camera, sample_layout
from hccepose.synth.shapes import DISTRACTOR_SHAPES, box_mesh, distractor_mesh
from hccepose.synth.textures import PROCEDURAL_KINDS, TextureSource, procedural_texture

W, H = 160, 120


def _models(folder: Path, with_info: bool = True) -> Path:
    """Two target meshes: a colour-graded box (asymmetric colours) and a cylinder, mm, centred."""
    box = trimesh.creation.box((60.0, 40.0, 25.0)).subdivide()
    v = np.asarray(box.vertices)
    col = ((v - v.min(0)) / np.ptp(v, 0) * 255).astype(np.uint8)
    cyl = trimesh.creation.cylinder(radius=20.0, height=70.0, sections=24)
    cv = np.asarray(cyl.vertices)
    save_models_dir(folder, {1: Mesh(v, box.faces, vertex_colors=col, name="box"),
                              3: Mesh(cv, cyl.faces, vertex_colors=np.full(cv.shape, 150, np.uint8), name="cyl")})
    if not with_info:
        (folder / "models_info.json").unlink()
    return folder


def _cfg(models: Path, out: Path, **kw) -> SynthConfig:
    base = dict(out=out, models_dir=models, split="test", scenes=2, images_per_scene=2, seed=7, width=W,
                height=H, targets_per_scene=(2, 3), distractors=2, supersample=1, progress=False)
    base.update(kw)
    return SynthConfig(**base)


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> Path:
    return _models(tmp_path_factory.mktemp("src") / "models")


@pytest.fixture(scope="module")
def dataset(models, tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "ds"
    summary = generate_split(_cfg(models, out))
    return out, summary


# --------------------------------------------------------------------------------- exact gt_info, hand-made


def _face_count(half_extent: float, centre_offset: float, z: float, f: float, c: float) -> tuple[int, int]:
    """Pixel centres i with |i - (c + f * centre_offset / z)| <= f * half_extent / z: (first i, count)."""
    lo = c + f * (centre_offset - half_extent) / z
    hi = c + f * (centre_offset + half_extent) / z
    first, last = int(np.ceil(lo)), int(np.floor(hi))
    return first, last - first + 1


def _quad(sx: float, sy: float) -> Mesh:
    """A single-layer rectangle in the z = 0 plane, centred: its silhouette facing the camera is exact."""
    v = np.array([[-sx / 2, -sy / 2, 0.0], [sx / 2, -sy / 2, 0.0], [sx / 2, sy / 2, 0.0], [-sx / 2, sy / 2, 0.0]])
    return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), name="quad")


K_TEST = np.array([[100.0, 0, 79.3], [0, 100.0, 59.6], [0, 0, 1]])


def test_annotate_counts_the_silhouette_outside_the_image_and_occlusion():
    R = np.eye(3)
    target, t = _quad(101.0, 61.0), np.array([-70.0, 10.0, 140.0])  # sticks out at the left border
    x0, nx = _face_count(50.5, -70.0, 140.0, 100.0, 79.3)
    y0, ny = _face_count(30.5, 10.0, 140.0, 100.0, 59.6)
    assert x0 < 0  # the test case is truncated
    occ, t_occ = _quad(30.0, 30.0), np.array([-40.0, 10.0, 95.0])  # in front: hides its rectangle
    ox0, onx = _face_count(15.0, -40.0, 95.0, 100.0, 79.3)
    oy0, ony = _face_count(15.0, 10.0, 95.0, 100.0, 59.6)
    ann = annotate_image([(target, R, t)], [(occ, R, t_occ)], K_TEST, W, H, delta=5.0)
    g = ann.infos[0]
    assert g.px_count_all == nx * ny
    assert tuple(g.bbox_obj) == (x0, y0, nx - 1, ny - 1)
    in_x = x0 + nx - max(x0, 0)
    assert ann.masks[0].sum() == in_x * ny == g.px_count_valid
    # the occluder's rectangle lies inside the visible part of the target
    assert ox0 >= 0 and ox0 + onx <= x0 + nx and oy0 >= y0 and oy0 + ony <= y0 + ny
    assert g.px_count_visib == in_x * ny - onx * ony
    assert g.visib_fract == pytest.approx(g.px_count_visib / (nx * ny))
    assert tuple(g.bbox_visib) == (0, y0, x0 + nx - 1, ny - 1)
    np.testing.assert_allclose(ann.depth[y0 + 1, x0 + nx - 2], 140.0, atol=1e-9)
    np.testing.assert_allclose(ann.depth[oy0 + 1, ox0 + 1], 95.0, atol=1e-9)
    assert ann.depth[0, W - 1] == 0.0  # background: no depth
    # wholly outside the image: still counted, nothing visible
    ann = annotate_image([(target, R, np.array([-250.0, 10.0, 140.0]))], [], K_TEST, W, H)
    fx0, fnx = _face_count(50.5, -250.0, 140.0, 100.0, 79.3)
    assert fx0 + fnx <= 0  # the case is outside
    g = ann.infos[0]
    assert g.px_count_all == fnx * ny and g.px_count_visib == 0
    assert tuple(g.bbox_visib) == (-1, -1, -1, -1) and tuple(g.bbox_obj) == (fx0, y0, fnx - 1, ny - 1)


@pytest.mark.parametrize("gap, visible", [(3.0, True), (10.0, False)])
def test_visibility_uses_the_bop_depth_tolerance(gap, visible):
    """An occluder closer by less than delta = 5 mm does not hide the target (BOP's definition)."""
    ann = annotate_image([(_quad(40.0, 40.0), np.eye(3), np.array([0.0, 0.0, 500.0]))],
                         [(_quad(20.0, 20.0), np.eye(3), np.array([0.0, 0.0, 500.0 - gap]))], K_TEST, W, H, delta=5.0)
    g = ann.infos[0]
    _, n_occ = _face_count(10.0, 0.0, 500.0 - gap, 100.0, 79.3)
    _, m_occ = _face_count(10.0, 0.0, 500.0 - gap, 100.0, 59.6)
    assert g.px_count_all - g.px_count_visib == (0 if visible else n_occ * m_occ)
    assert g.px_count_all == ann.masks[0].sum()


def test_touching_targets_get_disjoint_visible_masks():
    """b is 2 mm in front of a: a's pixels under b pass the delta test too, but b, the nearer, owns them."""
    a, b = _quad(40.0, 40.0), _quad(20.0, 20.0)
    ann = annotate_image([(a, np.eye(3), np.array([0.0, 0.0, 500.0])), (b, np.eye(3), np.array([5.0, 0, 498.0]))],
                         [], K_TEST, W, H)
    va, vb = ann.masks_visib
    assert not (va & vb).any()
    assert vb.sum() == ann.masks[1].sum() > 0
    assert va.sum() == ann.masks[0].sum() - (ann.masks[0] & ann.masks[1]).sum()


# --------------------------------------------------------------------------------- scene pieces


def test_textures_are_deterministic_and_varied(tmp_path):
    imgs = [procedural_texture(np.random.default_rng(3), 40, 50, k) for k in PROCEDURAL_KINDS]
    again = [procedural_texture(np.random.default_rng(3), 40, 50, k) for k in PROCEDURAL_KINDS]
    for a, b in zip(imgs, again):
        assert a.shape == (40, 50, 3) and a.dtype == np.uint8
        np.testing.assert_array_equal(a, b)
        assert a.std() > 2  # not a flat colour
    import cv2

    cv2.imwrite(str(tmp_path / "a.png"), np.full((30, 90, 3), (10, 20, 250), np.uint8))  # BGR on disk
    src = TextureSource(tmp_path, image_prob=1.0)
    crop = src.sample(np.random.default_rng(0), 24, 32)
    assert crop.shape == (24, 32, 3)
    np.testing.assert_array_equal(crop[5, 5], [250, 20, 10])  # read as RGB
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no images"):
        TextureSource(tmp_path / "empty")


@pytest.mark.parametrize("shape", DISTRACTOR_SHAPES)
def test_distractor_shapes_are_valid_centred_meshes(shape):
    m = distractor_mesh(np.random.default_rng(1), 100.0, np.zeros((8, 8, 3), np.uint8), shape)
    box_centre = (m.vertices.min(0) + m.vertices.max(0)) / 2
    np.testing.assert_allclose(box_centre, 0.0, atol=1e-9)
    assert np.ptp(m.vertices, axis=0).max() <= 100.0 + 1e-9
    assert m.uv.min() >= 0 and m.uv.max() <= 1


def test_resting_poses_of_a_box_put_each_face_down_more_often_the_larger():
    box = trimesh.creation.box((60.0, 40.0, 20.0))
    poses = resting_poses(Mesh(np.asarray(box.vertices), np.asarray(box.faces)))
    assert len(poses.probabilities) == 6 and poses.probabilities.sum() == pytest.approx(1.0)
    down = [int(np.argmax(np.abs(R[2]))) for R in poses.rotations]  # model axis along world z
    assert Counter(down) == {0: 2, 1: 2, 2: 2}
    for R in poses.rotations:
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
        assert np.max(np.abs(R[2])) == pytest.approx(1.0, abs=1e-9)  # a face exactly horizontal
    p_axis = {a: sum(p for p, d in zip(poses.probabilities, down) if d == a) for a in range(3)}
    assert p_axis[2] > p_axis[1] > p_axis[0]  # the 60 x 40 face (normal z) is the likeliest to end down


def test_resting_layouts_lie_stably_on_the_plane(models):
    """Every object touches z = 0 from above and its centre of mass is over its support polygon."""
    from scipy.spatial import Delaunay

    meshes, _ = load_models_dir(models)
    params = LayoutParams(targets_per_scene=(3, 3), distractors=3, placement="resting")
    for seed in range(3):
        layout = sample_layout(np.random.default_rng(seed), meshes, {1: 75.0, 3: 80.0}, [1, 3], params,
                               TextureSource(None))
        for p in layout.targets + layout.distractors:
            world = p.mesh.vertices @ p.R.T + p.t
            assert world[:, 2].min() == pytest.approx(0.0, abs=1e-6)
            tm = trimesh.Trimesh(p.mesh.vertices, p.mesh.faces, process=False)
            com = (tm.center_mass if tm.is_watertight else tm.convex_hull.center_mass) @ p.R.T + p.t
            contact = world[world[:, 2] < 1e-4, :2]
            assert len(contact) >= 3 and Delaunay(contact).find_simplex(com[:2]) >= 0


def test_look_at_points_the_optical_axis_at_the_target():
    pos, target = np.array([300.0, -200.0, 400.0]), np.array([10.0, 20.0, 5.0])
    R, t = look_at(pos, target, roll=0.3)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    p = R @ target + t
    np.testing.assert_allclose(p[:2], 0.0, atol=1e-9)
    assert p[2] == pytest.approx(np.linalg.norm(pos - target))
    np.testing.assert_allclose(R @ pos + t, 0.0, atol=1e-9)


def test_cameras_keep_the_plane_in_front():
    rng = np.random.default_rng(5)
    meshes = {1: box_mesh((50.0, 30.0, 20.0))}
    params = LayoutParams(distractors=2)
    tex = TextureSource()
    for _ in range(10):
        layout = sample_layout(rng, meshes, {1: 62.0}, [1], params, tex)
        for p in layout.targets + layout.distractors:  # nothing below the plane
            assert (p.mesh.vertices @ p.R.T + p.t)[:, 2].min() >= -1e-9
        cam = sample_camera(rng, layout, 587.0, 480, params)
        plane = camera_plane(layout, cam, near=10.0)
        if plane is not None:
            assert (plane.vertices @ cam.R_w2c.T + cam.t_w2c)[:, 2].min() >= 10.0 - 1e-9


# --------------------------------------------------------------------------------- written datasets


def test_written_files_read_back_and_recount(dataset, models):
    out, summary = dataset
    ds = BopDataset(out)
    assert sorted(ds.models_info) == [1, 3]
    split = ds.split("test")
    assert split.scene_ids == [0, 1]
    assert summary.images == 4 and summary.scenes == 2
    n_inst = 0
    for sid in split.scene_ids:
        scene = split.scene(sid)
        assert scene.image_ids == [0, 1]
        for im in scene.image_ids:
            cam = scene.camera(im)
            assert cam.depth_scale == pytest.approx(0.1) and cam.R_w2c is not None
            assert scene.rgb_path(im).suffix == ".png"
            rgb = scene.read_rgb(im)
            assert rgb.shape == (H, W, 3)
            depth = scene.read_depth(im)
            gts, infos = scene.gt(im), scene.gt_info(im)
            assert len(gts) == len(infos) >= 2
            assert any(g.visib_fract >= 0.1 for g in infos)  # no empty image
            masks = [scene.read_mask(im, k) for k in range(len(gts))]
            visibs = [scene.read_mask_visib(im, k) for k in range(len(gts))]
            owned = np.sum(visibs, axis=0)
            assert owned.max() <= 1  # visible masks are disjoint
            for gt, info, mask, visib in zip(gts, infos, masks, visibs):
                n_inst += 1
                assert not (visib & ~mask).any()  # visible part of the full silhouette
                assert info.px_count_visib == visib.sum()
                assert tuple(info.bbox_visib) == mask_box(visib)
                assert info.px_count_valid == (mask & (depth > 0)).sum()
                assert info.px_count_all >= mask.sum()
                assert info.visib_fract == pytest.approx(info.px_count_visib / info.px_count_all)
                x, y, w, h = info.bbox_obj
                if x >= 0 and y >= 0 and x + w < W and y + h < H:
                    assert info.px_count_all == mask.sum()
                    assert tuple(info.bbox_obj) == mask_box(mask)
                # the model at the GT pose explains the mask, the written depth and the visibility
                mesh = ds_mesh(models, gt.obj_id)
                r = render_object(mesh, cam.K, gt.R, gt.t, W, H)
                assert (r.mask != mask).sum() <= 2
                on = mask & r.mask
                d, tol = r.front_depth, 0.05 + 1e-3  # depth_scale / 2
                assert (depth[on] <= d[on] + tol).all()  # the scene depth is the nearest surface
                assert (d[visib & on] - depth[visib & on] <= 5.0 + tol).all()  # visible: within delta
                if visib.sum() > 20:  # mostly the front surface itself: the written depth is its depth
                    assert np.mean(np.abs(depth[visib & on] - d[visib & on]) <= tol) > 0.9
                hidden = on & ~visib
                other = owned.astype(bool) & ~visib
                assert ((d[hidden] - depth[hidden] > 5.0 - tol) | other[hidden]).all()
                # the model projected at the GT pose spans bbox_obj: the silhouette's pixel centres lie in the
                # hull of the projected vertices, and a corner misses at most a few pixel centres
                X = mesh.vertices @ gt.R.T + gt.t
                uv = X[:, :2] / X[:, 2:] @ cam.K[:2, :2].T + cam.K[:2, 2]
                lo, hi = uv.min(axis=0), uv.max(axis=0)
                assert (lo <= np.array([x, y]) + 1e-6).all() and (hi >= np.array([x + w, y + h]) - 1e-6).all()
                assert (lo > np.array([x, y]) - 3).all() and (hi < np.array([x + w, y + h]) + 3).all()
    assert n_inst == summary.instances


_MESH_CACHE: dict = {}


def ds_mesh(models: Path, obj_id: int) -> Mesh:
    if obj_id not in _MESH_CACHE:
        from hccepose.bop.models_dir import load_models_dir

        _MESH_CACHE.update(load_models_dir(models)[0])
    return _MESH_CACHE[obj_id]


def test_test_targets_match_gt_info(dataset):
    out, _ = dataset
    split = BopDataset(out).split("test")
    expected = []
    for sid in split.scene_ids:
        scene = split.scene(sid)
        for im in scene.image_ids:
            c = Counter(g.obj_id for g, i in zip(scene.gt(im), scene.gt_info(im)) if i.visib_fract >= 0.1)
            expected += [(sid, im, o, n) for o, n in sorted(c.items())]
    got = [(t.scene_id, t.im_id, t.obj_id, t.inst_count) for t in load_test_targets(out / "test_targets_bop19.json")]
    assert got == expected and len(got) > 0


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_any_workers_other_seed_differs(models, tmp_path):
    kw = dict(split="train_pbr", scenes=2, images_per_scene=1, supersample=2)
    generate_split(_cfg(models, tmp_path / "a", workers=1, **kw))
    generate_split(_cfg(models, tmp_path / "b", workers=2, **kw))
    a, b = _tree(tmp_path / "a"), _tree(tmp_path / "b")
    assert any(k.endswith(".jpg") for k in a)
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []
    generate_split(_cfg(models, tmp_path / "c", seed=8, **kw))
    c = _tree(tmp_path / "c")
    assert c["train_pbr/000000/rgb/000000.jpg"] != a["train_pbr/000000/rgb/000000.jpg"]
    assert c["train_pbr/000000/scene_gt.json"] != a["train_pbr/000000/scene_gt.json"]


# --------------------------------------------------------------------------------- errors


def test_missing_object_id_names_the_folder(models, tmp_path):
    with pytest.raises(ValueError, match=r"obj_ids.*\[2\].*models"):
        generate_split(_cfg(models, tmp_path / "x", obj_ids=(1, 2)))


def test_models_without_info_are_computed_with_a_warning(tmp_path, caplog):
    models = _models(tmp_path / "models", with_info=False)
    with caplog.at_level(logging.WARNING):
        s = generate_split(_cfg(models, tmp_path / "ds", scenes=1, images_per_scene=1, split="train_pbr"))
    assert "models_info.json" in caplog.text
    assert s.images == 1
    info = BopDataset(tmp_path / "ds").models_info[1]
    assert info.diameter == pytest.approx(np.sqrt(60**2 + 40**2 + 25**2))


@pytest.mark.parametrize("field, value, match", [
    ("scenes", 0, "scenes"), ("images_per_scene", -1, "images_per_scene"), ("min_visib", 1.5, "min_visib"),
    ("targets_per_scene", (3, 2), "targets_per_scene"), ("split", "a/b", "split"), ("distractors", -1, "distractors"),
    ("placement", "floating", "placement"),
])
def test_bad_config_names_the_field(models, tmp_path, field, value, match):
    with pytest.raises(ValueError, match=match):
        generate_split(_cfg(models, tmp_path / "x", **{field: value}))


def test_existing_split_needs_overwrite_and_impossible_cameras_fail_clearly(models, tmp_path):
    generate_split(_cfg(models, tmp_path / "ds", scenes=1, images_per_scene=1))
    with pytest.raises(FileExistsError, match="overwrite"):
        generate_split(_cfg(models, tmp_path / "ds", scenes=1, images_per_scene=1))
    # every camera would sit inside the objects: no valid camera, a clear error after the tries
    cfg = _cfg(models, tmp_path / "ds", scenes=1, images_per_scene=1, overwrite=True, max_camera_tries=3,
               max_layout_tries=2, layout=LayoutParams(object_fraction=(80.0, 90.0)))
    with pytest.raises(SynthError, match="no camera saw"):
        generate_split(cfg)
    cfg = replace(cfg, scenes=2, workers=2)  # a worker's error reaches the caller
    with pytest.raises(SynthError, match="no camera saw"):
        generate_split(cfg)


def test_a_dying_worker_is_an_error_not_a_hang(models, tmp_path, monkeypatch):
    import os

    from hccepose.synth import scene_writer

    monkeypatch.setattr(scene_writer, "write_scene", lambda ctx, scene_id, on_image=None: os._exit(3))
    with pytest.raises(SynthError, match="worker process died"):
        generate_split(_cfg(models, tmp_path / "ds", scenes=2, workers=2))


def test_cli_writes_a_split_and_reports_bad_arguments(models, tmp_path, capsys):
    rc = cli_main(["synth", "--models", str(models), "--out", str(tmp_path / "ds"), "--split", "val",
                   "--scenes", "1", "--images-per-scene", "1", "--seed", "3", "--width", "96", "--height", "72",
                   "--distractors", "1", "--no-progress"])
    assert rc == 0
    assert '"images": 1' in capsys.readouterr().out
    assert (tmp_path / "ds" / "val" / "000000" / "rgb" / "000000.png").is_file()
    assert not (tmp_path / "ds" / "test_targets_bop19.json").exists()
    rc = cli_main(["synth", "--models", str(models), "--out", str(tmp_path / "e"), "--scenes", "0"])
    assert rc == 2 and "scenes" in capsys.readouterr().err
    rc = cli_main(["synth", "--models", str(tmp_path / "nope"), "--out", str(tmp_path / "e")])
    assert rc == 2 and "nope" in capsys.readouterr().err
    rc = cli_main(["synth", "--objects", "no-such-object", "--out", str(tmp_path / "e")])
    assert rc == 2 and "no-such-object" in capsys.readouterr().err
    rc = cli_main(["synth", "--models", str(models), "--out", str(tmp_path / "e"), "--textures-dir", "/nonexistent"])
    assert rc == 2 and "--textures-dir" in capsys.readouterr().err


def test_builtin_objects(tmp_path):
    objects = pytest.importorskip("hccepose.synth.objects")
    name = sorted(objects.BUILTIN_OBJECTS)[0]
    s = generate_split(SynthConfig(out=tmp_path / "ds", objects=(name,), scenes=1, images_per_scene=1, width=W,
                                   height=H, distractors=1, supersample=1, progress=False))
    assert s.obj_ids == [1] and s.images == 1
    assert (tmp_path / "ds" / "models" / "obj_000001.ply").is_file()
