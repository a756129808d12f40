"""The numba rasteriser against closed forms: exact ray/triangle hits of the very mesh, analytic sphere, box
and torus depths, the pixel-centre convention, scene masks, shading and anti-aliasing, and forked workers."""

from __future__ import annotations

import multiprocessing
import warnings

import numpy as np
import pytest
import trimesh
from ray_reference import ray_triangle_hits

from hccepose.core.geometry import rotation_about_axis
from hccepose.mesh import Mesh
from hccepose.render import Light, rasterise, render_object, render_rgb, render_scene, supersampled_camera
from hccepose.render.shading import corner_normals


def camera(f: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Ray direction with z = 1 through every pixel centre (i, j) (image point (i, j)), shape (H, W, 3)."""
    jj, ii = np.mgrid[0:height, 0:width].astype(np.float64)
    pts = np.stack([ii, jj, np.ones_like(ii)], axis=-1)
    return pts @ np.linalg.inv(K).T


def ray_mesh_hits(mesh: Mesh, K, R, t, width: int, height: int, tol: float = 0.0) -> np.ndarray:
    """z of every pixel ray's hit with every triangle, (H, W, M), NaN on a miss (see ray_reference)."""
    jj, ii = np.mgrid[0:height, 0:width].astype(np.float64)
    uv = np.stack([ii, jj], axis=-1).reshape(-1, 2)
    return ray_triangle_hits(mesh, K, R, t, uv, tol).reshape(height, width, -1)


def sphere_ray_depths(K, width, height, centre, radius):
    """Analytic near/far z of each pixel ray with a sphere (NaN where it misses)."""
    d = pixel_rays(K, width, height)
    a = (d * d).sum(-1)
    b = -2.0 * d @ centre
    c = centre @ centre - radius**2
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        root = np.sqrt(disc)
    return (-b - root) / (2 * a), (-b + root) / (2 * a)


def icosphere(subdivisions: int, radius: float) -> Mesh:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return Mesh(m.vertices, m.faces, name=f"icosphere{subdivisions}")


def random_rotation(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rotation_about_axis(rng.normal(size=3), rng.uniform(0, np.pi))


def test_exact_against_ray_triangle_intersection_of_the_mesh():
    """Every pixel: nearest/farthest z equals the closed-form hit of that mesh's triangles (float64 ~1e-12)."""
    mesh = icosphere(2, 50.0)
    K = camera(300.0, 40.3, 29.7)
    R, t = random_rotation(0), np.array([3.0, -2.0, 300.0])
    W, H = 80, 60
    buf = rasterise(mesh.vertices @ R.T + t, mesh.faces, K, W, H)
    strict = ray_mesh_hits(mesh, K, R, t, W, H, tol=-1e-9)
    loose = ray_mesh_hits(mesh, K, R, t, W, H, tol=1e-9)
    inside, maybe = ~np.isnan(strict).all(-1), ~np.isnan(loose).all(-1)
    mask = buf.front_tri >= 0
    assert inside.sum() > 1000
    assert np.all(mask[inside]) and not np.any(mask & ~maybe)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        z_near, z_far = np.nanmin(loose, -1), np.nanmax(loose, -1)
    radius = 50.0
    assert np.abs(buf.front_z[inside] - z_near[inside]).max() < 1e-9 * radius
    assert np.abs(buf.back_z[inside] - z_far[inside]).max() < 1e-9 * radius
    # the float32 maps: depth rounds the float64 z; xyz is the object-frame point on that ray at that depth
    r = render_object(mesh, K, R, t, W, H)
    assert np.array_equal(r.mask, mask)
    assert np.abs(r.front_depth[inside] - z_near[inside]).max() < 1e-6 * radius
    assert np.abs(r.back_depth[inside] - z_far[inside]).max() < 1e-6 * radius
    for xyz, z in ((r.front_xyz, z_near), (r.back_xyz, z_far)):
        cam = xyz[inside].astype(np.float64) @ R.T + t
        expect = pixel_rays(K, W, H)[inside] * z[inside, None]
        assert np.abs(cam - expect).max() < 1e-4  # float32 rounding of ~50 mm coordinates
    assert np.all(r.front_xyz[~mask] == 0) and np.all(r.back_depth[~mask] == 0)


def test_fine_icosphere_brackets_the_analytic_sphere():
    """A convex mesh lies between its inscribed and circumscribed spheres, so its exact front/back depth is
    bracketed by those spheres' closed-form depths; the gap shrinks with subdivision."""
    K = camera(500.0, 64.0, 48.0)
    centre = np.array([2.0, -1.0, 250.0])
    W, H = 128, 96
    errors = []
    for level in (2, 4):
        mesh = icosphere(level, 40.0)
        tri = mesh.vertices[mesh.faces]
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        r_in = np.min(np.abs((normal * tri[:, 0]).sum(1)) / np.linalg.norm(normal, axis=1))
        r = render_object(mesh, K, random_rotation(level), centre, W, H)
        out_near, out_far = sphere_ray_depths(K, W, H, centre, 40.0)
        in_near, in_far = sphere_ray_depths(K, W, H, centre, r_in)
        hit_in, hit_out = ~np.isnan(in_near), ~np.isnan(out_near)
        assert np.all(r.mask[hit_in]) and not np.any(r.mask & ~hit_out)
        tol = 1e-4  # float32 depth at 250 mm
        assert np.all(r.front_depth[hit_in] >= out_near[hit_in] - tol)
        assert np.all(r.front_depth[hit_in] <= in_near[hit_in] + tol)
        assert np.all(r.back_depth[hit_in] <= out_far[hit_in] + tol)
        assert np.all(r.back_depth[hit_in] >= in_far[hit_in] - tol)
        central = ~np.isnan(sphere_ray_depths(K, W, H, centre, 0.8 * 40.0)[0])
        errors.append(np.abs(r.front_depth[central] - out_near[central]).max())
    assert errors[1] < errors[0] / 10 and errors[1] < 2.5e-3 * 40.0  # tessellation error of 5120 faces


def test_box_axis_aligned_depths_edges_and_pixel_centres():
    """Box 40 x 30 x 20 mm at z = 410: front face at z = 400 projects to exactly u in [295, 345] and
    v in [221.25, 258.75] (f = 500, c = (320, 240)); pixels on the integer edges are included."""
    box = trimesh.creation.box((40.0, 30.0, 20.0))
    mesh = Mesh(box.vertices, box.faces)
    K = camera(500.0, 320.0, 240.0)
    W, H = 640, 480
    r = render_object(mesh, K, np.eye(3), np.array([0.0, 0.0, 410.0]), W, H)
    rows = np.flatnonzero(r.mask.any(1))
    cols = np.flatnonzero(r.mask.any(0))
    assert (cols[0], cols[-1]) == (295, 345) and (rows[0], rows[-1]) == (222, 258)
    assert r.mask.sum() == 51 * 37  # a full rectangle: no cracks along the faces' diagonals
    assert np.all(r.front_depth[r.mask] == 400.0)
    assert np.allclose(r.front_xyz[r.mask][:, 2], -10.0)
    # back: the far face (z = 420) where the ray reaches it, else a side wall -- closed form by slabs
    d = pixel_rays(K, W, H)
    with np.errstate(divide="ignore"):
        exits = [np.where(d[..., a] != 0, half / np.abs(d[..., a]), np.inf) for a, half in ((0, 20.0), (1, 15.0))]
    far = np.minimum(np.minimum(*exits), 420.0)
    assert np.abs(r.back_depth[r.mask] - far[r.mask]).max() < 1e-4
    inner = r.mask & (far == 420.0)
    assert inner.sum() > 1000 and np.allclose(r.back_xyz[inner][:, 2], 10.0)


def test_torus_back_is_the_farthest_of_four_hits():
    """A torus seen side-on: rays through the hole region cross the tube twice (4 hits); back = the last."""
    tm = trimesh.creation.torus(major_radius=40.0, minor_radius=10.0, major_sections=48, minor_sections=16)
    mesh = Mesh(tm.vertices, tm.faces)
    R = rotation_about_axis([1.0, 0.0, 0.0], np.pi / 2)  # torus axis (z) -> camera -y: seen side-on
    t = np.array([0.0, 0.0, 300.0])
    K = camera(400.0, 40.0, 20.0)
    W, H = 80, 40
    r = render_object(mesh, K, R, t, W, H)
    hits = ray_mesh_hits(mesh, K, R, t, W, H, tol=1e-9)
    z = np.sort(hits, axis=-1)  # NaN last; a ray through a shared edge hits both triangles: count once
    n_hits = (~np.isnan(z[..., :1])).sum(-1) + (np.diff(z, axis=-1) > 1e-6).sum(-1)
    four = n_hits == 4
    assert four.sum() > 50
    assert np.abs(r.back_depth[four] - np.nanmax(hits[four], -1)).max() < 1e-4
    assert np.abs(r.front_depth[four] - np.nanmin(hits[four], -1)).max() < 1e-4
    # centre row: the tube's equator is a 48-gon inscribed in the circle of radius 50 about (0, 0, 300)
    row = 20
    cols = np.flatnonzero(four[row])
    near, far = sphere_ray_depths(K, W, H, t, 50.0)
    sagitta = 50.0 * (1 - np.cos(np.pi / 48))
    assert np.all(np.abs(r.back_depth[row, cols] - far[row, cols]) < 3 * sagitta)
    assert np.all(r.back_depth[row, cols] - r.front_depth[row, cols] > 60.0)  # near tube to far tube


def test_single_layer_plane_front_equals_back():
    """A square plate seen at a grazing 80 degrees: one surface, so front == back, at the plane's depth."""
    v = np.array([[-30.0, -30.0, 0.0], [30.0, -30.0, 0.0], [30.0, 30.0, 0.0], [-30.0, 30.0, 0.0]])
    mesh = Mesh(v, [[0, 1, 2], [0, 2, 3]])
    R = rotation_about_axis([0.0, 1.0, 0.0], np.deg2rad(80.0))
    t = np.array([0.0, 0.0, 200.0])
    K = camera(300.0, 32.0, 32.0)
    buf = rasterise(mesh.vertices @ R.T + t, mesh.faces, K, 64, 64)
    m = buf.front_tri >= 0
    assert m.sum() > 100
    assert np.abs(buf.front_z[m] - buf.back_z[m]).max() < 1e-9
    n = R[:, 2]
    d = pixel_rays(K, 64, 64)[m]
    assert np.abs(buf.front_z[m] - (n @ t) / (d @ n)).max() < 1e-9
    # exactly edge-on: zero projected area, covers nothing, no NaN anywhere
    R90 = rotation_about_axis([0.0, 1.0, 0.0], np.pi / 2)
    r = render_object(mesh, K, R90, t, 64, 64)
    assert np.all(np.isfinite(r.front_depth)) and np.all(np.isfinite(r.back_xyz))
    assert r.mask.sum() <= 64 and np.all(r.front_depth[r.mask] == r.back_depth[r.mask])


def test_pixel_centre_convention():
    """A vertex projected to integer point (10, 7) covers pixel (10, 7); a triangle inside the square
    (10, 11) x (7, 8) that contains no integer point covers nothing (an OpenGL +0.5 renderer would)."""
    K = camera(100.0, 0.0, 0.0)
    z = 100.0

    def tri(points_uv):
        pts = [[u * z / 100.0, v * z / 100.0, z] for u, v in points_uv]
        return Mesh(np.array(pts), [[0, 1, 2]])

    r = render_object(tri([(10.0, 7.0), (10.4, 7.0), (10.0, 7.4)]), K, np.eye(3), np.zeros(3), 20, 12)
    assert list(zip(*np.nonzero(r.mask))) == [(7, 10)]
    assert r.front_depth[7, 10] == pytest.approx(100.0)
    r = render_object(tri([(10.2, 7.2), (10.8, 7.2), (10.5, 7.8)]), K, np.eye(3), np.zeros(3), 20, 12)
    assert r.mask.sum() == 0


def test_no_cracks_where_edges_and_vertices_pass_through_pixel_centres():
    """A 4 x 4-cell grid plate whose vertices and diagonals lie on pixel centres: every pixel of the
    13 x 13 square is covered (shared edges and shared vertices are never dropped)."""
    a = np.arange(5) * 3.0 + 2.0
    uu, vv = np.meshgrid(a, a)
    verts = np.stack([uu.ravel(), vv.ravel(), np.full(25, 100.0)], 1)  # f = 100, c = 0: u = X
    faces = []
    for r in range(4):
        for c in range(4):
            p = 5 * r + c
            faces += [[p, p + 1, p + 6], [p, p + 6, p + 5]]
    mesh = Mesh(verts, faces)
    r = render_object(mesh, camera(100.0, 0.0, 0.0), np.eye(3), np.zeros(3), 20, 20)
    expect = np.zeros((20, 20), bool)
    expect[2:15, 2:15] = True
    assert np.array_equal(r.mask, expect)
    assert np.all(r.front_depth[expect] == 100.0) and np.all(r.back_depth[expect] == 100.0)
    assert np.allclose(r.front_xyz[expect][:, :2], np.argwhere(expect)[:, ::-1])


def make_scene():
    sphere = icosphere(3, 30.0)
    tm = trimesh.creation.torus(35.0, 12.0, 32, 16)
    box = trimesh.creation.box((50.0, 40.0, 30.0))
    meshes = [sphere, Mesh(tm.vertices, tm.faces), Mesh(box.vertices, box.faces)]
    poses = [(np.eye(3), np.array([-20.0, 0.0, 400.0])), (random_rotation(1), np.array([20.0, 10.0, 430.0])),
             (random_rotation(2), np.array([0.0, -25.0, 460.0]))]
    return meshes, poses


def test_scene_visible_masks_partition_and_nearest_depth():
    meshes, poses = make_scene()
    K = camera(500.0, 80.0, 60.0)
    W, H = 160, 120
    sc = render_scene(meshes, poses, K, W, H)
    singles = [render_object(m, K, R, t, W, H) for m, (R, t) in zip(meshes, poses)]
    covered = np.any([s.mask for s in singles], axis=0)
    for k, s in enumerate(singles):
        assert np.array_equal(sc.masks[k], s.mask)
        assert not np.any(sc.masks_visib[k] & ~s.mask)
    stack = np.stack(sc.masks_visib)
    assert np.array_equal(stack.sum(0), covered.astype(int))  # a partition of the covered pixels
    assert np.array_equal(sc.instance_ids >= 0, covered)
    depths = np.stack([np.where(s.mask, s.front_depth, np.inf) for s in singles])
    assert np.array_equal(sc.depth[covered], depths.min(0)[covered])
    assert np.array_equal(sc.instance_ids[covered], depths.argmin(0)[covered])
    assert np.all(sc.depth[~covered] == 0)
    overlaps = [(sc.masks[a] & sc.masks[b]).sum() for a in range(3) for b in range(a + 1, 3)]
    assert max(overlaps) > 100  # the scene really has occlusion


def quad(size: float, z: float, **kwargs) -> Mesh:
    h = size / 2
    v = np.array([[-h, -h, z], [h, -h, z], [h, h, z], [-h, h, z]])
    return Mesh(v, [[0, 1, 2], [0, 2, 3]], **kwargs)


def test_supersampled_camera_and_antialiased_edge():
    """A white quad whose left edge lies on image column u = 10.0: with 2x2 supersampling the sub-pixel
    centres of pixel 10 are at u = 9.75 and 10.25, so its coverage is exactly 1/2."""
    K = camera(100.0, 0.0, 0.0)
    Ks = supersampled_camera(K, 2)
    assert np.allclose(Ks @ np.linalg.solve(K, [3.0, 4.0, 1.0]), [2 * 3 + 0.5, 2 * 4 + 0.5, 1.0])
    white = np.full((4, 3), 255, np.uint8)
    v = np.array([[10.0, -5.0, 100.0], [40.0, -5.0, 100.0], [40.0, 40.0, 100.0], [10.0, 40.0, 100.0]])
    mesh = Mesh(v, [[0, 1, 2], [0, 2, 3]], vertex_colors=white)
    bg = np.full((20, 20, 3), 100, np.uint8)
    img = render_rgb([mesh], [(np.eye(3), np.zeros(3))], K, 20, 20, lights=[], ambient=1.0, specular=0.0,
                     background=bg, supersample=2)
    assert np.all(img[5:15, 11:15] == 255) and np.all(img[5:15, :10] == 100)
    assert np.all(np.abs(img[5:15, 10].astype(int) - 177.5) <= 0.5)  # 0.5 * 255 + 0.5 * 100, rounded


def test_rgb_texture_vertex_colours_and_lambert():
    K = camera(200.0, 16.0, 16.0)
    pose = [(np.eye(3), np.zeros(3))]
    # texture: left half red, right half blue; uv spans the quad (u right, v up)
    tex = np.zeros((2, 2, 3), np.uint8)
    tex[:, 0] = (255, 0, 0)
    tex[:, 1] = (0, 0, 255)
    uv = np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]])  # image y down -> v up
    mesh = quad(10.0, 100.0, uv=uv, texture=tex)  # spans pixels 6..26
    img = render_rgb([mesh], pose, K, 32, 32, lights=[], ambient=1.0, specular=0.0, supersample=1)
    assert tuple(img[16, 7]) == (255, 0, 0) and tuple(img[16, 25]) == (0, 0, 255)
    assert tuple(img[16, 3]) == (0, 0, 0)
    assert abs(int(img[16, 16, 0]) - 128) <= 2  # bilinear blend at the texture's centre
    # Lambert: headlight on a plate facing the camera, tilted by 60 degrees -> cos = 1/2
    grey = quad(40.0, 0.0, vertex_colors=np.full((4, 3), 200, np.uint8))
    lights = [Light([0.0, 0.0, -1.0])]
    tilt = rotation_about_axis([0.0, 1.0, 0.0], np.pi / 3)
    img = render_rgb([grey], [(tilt, np.array([0.0, 0.0, 100.0]))], K, 32, 32, lights=lights, ambient=0.0,
                     specular=0.0, supersample=1)
    # the normal is exact; the view varies a little per pixel but the diffuse term only uses n.l
    assert abs(int(img[16, 16, 0]) - round(200 * 0.5)) <= 1
    a = render_rgb([grey], [(tilt, np.array([0.0, 0.0, 100.0]))], K, 32, 32, rng=3)
    b = render_rgb([grey], [(tilt, np.array([0.0, 0.0, 100.0]))], K, 32, 32, rng=3)
    assert np.array_equal(a, b) and a.dtype == np.uint8 and a.shape == (32, 32, 3)


def test_corner_normals_keep_sharp_box_edges():
    box = trimesh.creation.box((2.0, 2.0, 2.0))  # 8 shared vertices
    cn = corner_normals(np.asarray(box.vertices, float), np.asarray(box.faces, np.int64))
    tri = box.vertices[box.faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    assert np.allclose(cn, fn[:, None, :])


def test_near_plane_and_bad_input():
    mesh = icosphere(1, 10.0)
    K = camera(100.0, 10.0, 10.0)
    behind = rasterise(mesh.vertices + [0.0, 0.0, -50.0], mesh.faces, K, 20, 20)
    assert behind.n_skipped == len(mesh.faces) and not behind.mask.any()
    crossing = rasterise(mesh.vertices + [0.0, 0.0, 5.0], mesh.faces, K, 20, 20)
    assert 0 < crossing.n_skipped < len(mesh.faces)
    R, t = np.eye(3), np.array([0.0, 0.0, 100.0])
    with pytest.raises(ValueError, match="K"):
        render_object(mesh, np.eye(2), R, t, 20, 20)
    with pytest.raises(ValueError, match="K"):
        render_object(mesh, camera(np.nan, 1, 1), R, t, 20, 20)
    with pytest.raises(ValueError, match="fx"):
        render_object(mesh, camera(-5.0, 1, 1), R, t, 20, 20)
    with pytest.raises(ValueError, match="NaN"):
        render_object(mesh, K, R, [0.0, np.nan, 1.0], 20, 20)
    with pytest.raises(ValueError, match="rotation"):
        render_object(mesh, K, 2 * R, t, 20, 20)
    with pytest.raises(ValueError, match="width"):
        render_object(mesh, K, R, t, 0, 20)
    with pytest.raises(ValueError, match="height"):
        render_object(mesh, K, R, t, 20, 2.5)
    with pytest.raises(TypeError, match="Mesh"):
        render_object((mesh.vertices, mesh.faces), K, R, t, 20, 20)
    with pytest.raises(ValueError, match="face"):
        Mesh(mesh.vertices, np.zeros((0, 3)))
    with pytest.raises(ValueError, match="NaN"):
        Mesh(np.full((3, 3), np.nan), [[0, 1, 2]])
    with pytest.raises(ValueError, match="same length"):
        render_scene([mesh], [], K, 20, 20)
    with pytest.raises(ValueError, match="background"):
        render_rgb([mesh], [(R, t)], K, 20, 20, background=np.zeros((5, 5, 3), np.uint8))
    with pytest.raises(ValueError, match="supersample"):
        render_rgb([mesh], [(R, t)], K, 20, 20, supersample=0)


def _render_in_worker(_):
    mesh = icosphere(2, 20.0)
    r = render_object(mesh, camera(200.0, 16.0, 16.0), np.eye(3), np.array([0.0, 0.0, 150.0]), 32, 32)
    return int(r.mask.sum()), float(r.back_depth.sum())


def test_works_in_forked_workers():
    expected = _render_in_worker(0)
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(2) as pool:
        results = pool.map(_render_in_worker, range(2))
    assert results == [expected, expected] and expected[0] > 100


def test_objects_outside_the_view_and_partly_cut_by_the_border():
    mesh = icosphere(2, 20.0)
    K = camera(200.0, 16.0, 16.0)
    away = (np.eye(3), np.array([500.0, 0.0, 150.0]))
    r = render_object(mesh, K, *away, 32, 32)
    assert not r.mask.any() and not r.back_depth.any()
    bg = np.random.default_rng(0).integers(0, 256, (32, 32, 3)).astype(np.uint8)
    assert np.array_equal(render_rgb([mesh], [away], K, 32, 32, background=bg), bg)
    sc = render_scene([mesh, mesh], [away, (np.eye(3), np.array([0.0, 0.0, 150.0]))], K, 32, 32)
    assert not sc.masks[0].any() and sc.masks_visib[1].sum() > 100
    # cut by the image border: the window is clipped, the visible part equals the big render's crop
    edge = (np.eye(3), np.array([15.0, 0.0, 150.0]))
    big = render_object(mesh, camera(200.0, 16.0, 16.0), *edge, 64, 32)
    cut = render_object(mesh, K, *edge, 32, 32)
    assert cut.mask[:, -1].any()
    assert np.array_equal(cut.mask, big.mask[:, :32])
    assert np.abs(cut.back_xyz - big.back_xyz[:, :32]).max() < 1e-4


def test_kernels_load_from_the_numba_cache_in_a_new_process():
    """After this process has compiled (and cached) the kernels, a fresh interpreter loads them."""
    import subprocess
    import sys

    _render_in_worker(0)
    code = ("import numpy as np; from hccepose.mesh import Mesh; from hccepose.render import render_object;"
            "from hccepose.render.raster import _raster_kernel as k;"
            "m = Mesh(np.array([[0, 0, 100.0], [10, 0, 100], [0, 10, 100]]), [[0, 1, 2]]);"
            "render_object(m, np.array([[100.0, 0, 5], [0, 100, 5], [0, 0, 1]]), np.eye(3), np.zeros(3), 10, 10);"
            "print(sum(k.stats.cache_hits.values()), sum(k.stats.cache_misses.values()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    hits, misses = map(int, out.stdout.split())
    assert hits >= 1 and misses == 0
