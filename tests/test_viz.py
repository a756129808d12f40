"""hccepose.report.viz: overlays land on the silhouette boundary and the projected box, strips hold the codes."""

import cv2
import numpy as np
import pytest
import trimesh

from hccepose.bop import ModelInfo
from hccepose.core import codec
from hccepose.core.geometry import project, rotation_about_axis
from hccepose.mesh import Mesh
from hccepose.render import render_object
from hccepose.report import viz

W, H = 128, 96
K = np.array([[150.0, 0.0, 63.5], [0.0, 150.0, 47.0], [0.0, 0.0, 1.0]])
GREEN, RED = (0, 255, 0), (255, 0, 0)


@pytest.fixture(scope="module")
def box():
    tm = trimesh.creation.box(extents=(40.0, 30.0, 20.0))
    mesh = Mesh(tm.vertices, tm.faces, name="box")
    info = ModelInfo(diameter=float(np.linalg.norm([40, 30, 20])), min_xyz=[-20, -15, -10], size_xyz=[40, 30, 20])
    return mesh, info


def pose(angle=0.5, t=(0.0, 0.0, 300.0)):
    R = rotation_about_axis([1.0, 2.0, 0.5], angle)
    return R, np.array(t, dtype=float)


def is_colour(img, colour):
    return np.all(img == np.array(colour, dtype=np.uint8), axis=-1)


def boundary(mask, kernel_shape=cv2.MORPH_RECT):
    inner = cv2.erode(mask.astype(np.uint8), cv2.getStructuringElement(kernel_shape, (3, 3)),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return mask & ~inner.astype(bool)


def test_contour_on_silhouette_boundary(box):
    mesh, _ = box
    R, t = pose()
    mask = render_object(mesh, K, R, t, W, H).mask
    img = viz.draw_pose_overlay(np.zeros((H, W, 3), np.uint8), K, mesh, R, t, color=GREEN, box3d=False, thickness=1)
    green = is_colour(img, GREEN)
    assert green.sum() > 50
    # every drawn pixel is a silhouette pixel with an outside 8-neighbour, and none is drawn elsewhere
    assert not np.any(green & ~boundary(mask))
    # the 4-connected boundary (pixels with an outside 4-neighbour) is drawn nearly entirely
    edge4 = boundary(mask, cv2.MORPH_CROSS)
    assert np.count_nonzero(green & edge4) >= 0.95 * np.count_nonzero(edge4)
    # nothing else changed
    assert np.all(img[~green] == 0)


def test_gt_contour_drawn_under_estimate(box):
    mesh, _ = box
    R, t = pose()
    t_gt = t + np.array([12.0, 0.0, 0.0])
    img = viz.draw_pose_overlay(np.full((H, W, 3), 40, np.uint8), K, mesh, R, t, gt_pose=(R, t_gt), box3d=False,
                                thickness=1)
    gt_edge = boundary(render_object(mesh, K, R, t_gt, W, H).mask)
    est_edge = boundary(render_object(mesh, K, R, t, W, H).mask)
    red, green = is_colour(img, RED), is_colour(img, GREEN)
    assert red.sum() > 30 and green.sum() > 30
    assert not np.any(red & ~gt_edge) and not np.any(green & ~est_edge)
    # the estimate is drawn last: its contour is complete even where it crosses the GT's
    alone = viz.draw_pose_overlay(np.full((H, W, 3), 40, np.uint8), K, mesh, R, t, box3d=False, thickness=1)
    np.testing.assert_array_equal(green, is_colour(alone, GREEN))
    assert np.any(green & gt_edge)


def _segment_distance(points, a, b):
    ab = b - a
    s = np.clip(((points - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
    return np.linalg.norm(points - (a + s[:, None] * ab), axis=1)


def test_box_corners_and_projection(box):
    mesh, info = box
    corners = viz.box_corners(info)
    assert corners.shape == (8, 3)
    np.testing.assert_allclose(corners.min(axis=0), [-20, -15, -10])
    np.testing.assert_allclose(corners.max(axis=0), [20, 15, 10])
    np.testing.assert_allclose(viz.box_corners(mesh), corners)
    assert len(viz.BOX_EDGES) == 12
    # each edge joins corners one box side apart
    lengths = sorted(np.linalg.norm(corners[a] - corners[b]) for a, b in viz.BOX_EDGES)
    np.testing.assert_allclose(lengths, [20] * 4 + [30] * 4 + [40] * 4)

    R, t = pose(0.7, (3.0, -2.0, 260.0))
    info_big = ModelInfo(diameter=80.0, min_xyz=[-25, -20, -14], size_xyz=[50, 40, 28])  # box drawn outside mesh
    img = viz.draw_pose_overlay(np.zeros((H, W, 3), np.uint8), K, mesh, R, t, color=GREEN, info=info_big,
                                thickness=1)
    uv = project(K, R, t, viz.box_corners(info_big))
    inside = (uv[:, 0] > 0) & (uv[:, 0] < W - 1) & (uv[:, 1] > 0) & (uv[:, 1] < H - 1)
    assert inside.sum() >= 6
    green = is_colour(img, GREEN)
    for u, v in np.round(uv[inside]).astype(int):
        assert green[v - 1:v + 2, u - 1:u + 2].any(), f"no box pixel at corner ({u}, {v})"
    # every drawn pixel is on a projected edge or on the silhouette boundary
    ys, xs = np.nonzero(green)
    pts = np.stack([xs, ys], axis=1).astype(float)
    d_edge = np.min([_segment_distance(pts, uv[a], uv[b]) for a, b in viz.BOX_EDGES], axis=0)
    on_contour = boundary(render_object(mesh, K, R, t, W, H).mask)[ys, xs]
    assert np.all((d_edge <= 1.0) | on_contour)
    assert np.count_nonzero(d_edge <= 1.0) > 100


def test_overlay_input_checks(box):
    mesh, _ = box
    R, t = pose()
    with pytest.raises(ValueError, match="image_rgb"):
        viz.draw_pose_overlay(np.zeros((H, W), np.uint8), K, mesh, R, t)
    with pytest.raises(ValueError, match="gt_pose"):
        viz.draw_pose_overlay(np.zeros((H, W, 3), np.uint8), K, mesh, R, t, gt_pose=(R, t[:2]))


def test_coordinate_colours(box):
    _, info = box
    xyz = np.array([[[-20, -15, -10], [20, 15, 10]], [[0, 0, 0], [30, -40, 5]]], dtype=float)
    mask = np.array([[True, True], [True, False]])
    rgb = viz.coordinate_colours(xyz, info, mask)
    assert rgb.dtype == np.uint8 and rgb.shape == (2, 2, 3)
    np.testing.assert_array_equal(rgb[0, 0], [0, 0, 0])
    np.testing.assert_array_equal(rgb[0, 1], [255, 255, 255])
    np.testing.assert_array_equal(rgb[1, 0], [128, 128, 128])  # 0.5 * 255 = 127.5 rounds to even 128
    np.testing.assert_array_equal(rgb[1, 1], [0, 0, 0])  # outside the mask
    with pytest.raises(ValueError, match="mask"):
        viz.coordinate_colours(xyz, info, mask[:1])


@pytest.fixture(scope="module")
def maps(box):
    mesh, info = box
    R, t = pose(0.9, (0.0, 0.0, 150.0))
    r = render_object(mesh, K[[0, 1, 2]] * [[0.5], [0.5], [1]], R, t, 48, 40)
    assert r.mask.sum() > 100
    return r.mask, r.front_xyz, r.back_xyz, info


def _tile(strip, layout, key, h, w):
    y0, x0 = layout[key]
    return strip[y0:y0 + h, x0:x0 + w]


def test_code_map_strip_layout_and_levels(maps):
    mask, front, back, info = maps
    h, w = mask.shape
    strip = viz.code_map_strip(mask, front, back, info)
    layout = viz.strip_layout(h, w)
    assert strip.dtype == np.uint8
    assert strip.shape == (2 * (viz.LABEL_H + h + viz.GAP), 10 * w + 11 * viz.GAP, 3) == (*layout["size"], 3)
    np.testing.assert_array_equal(_tile(strip, layout, "mask", h, w)[..., 0], mask * 255)
    np.testing.assert_array_equal(_tile(strip, layout, "front_xyz", h, w), viz.coordinate_colours(front, info, mask))
    np.testing.assert_array_equal(_tile(strip, layout, "back_xyz", h, w), viz.coordinate_colours(back, info, mask))
    for name, xyz in (("front", front), ("back", back)):
        codes = codec.encode(np.clip(codec.normalise(xyz.astype(np.float64), info), 0, 1), "hcce", 8)
        for i in range(8):
            tile = _tile(strip, layout, f"{name}_C{i + 1}", h, w)
            expected = np.round(codes[..., [i, 8 + i, 16 + i]] * 255).astype(np.uint8)
            np.testing.assert_array_equal(tile[mask], expected[mask])
            assert np.all(tile[~mask] == 0)
    # finer levels oscillate faster: more 1/2-crossings of the x code between neighbouring mask pixels
    pairs = mask[:, 1:] & mask[:, :-1]

    def crossings(level: int) -> int:
        high = _tile(strip, layout, f"front_C{level}", h, w)[..., 0] >= 128
        return int(np.count_nonzero((high[:, 1:] != high[:, :-1]) & pairs))

    assert crossings(8) > 3 * crossings(1) > 0


def test_code_map_strip_given_codes_and_cce(maps):
    mask, front, back, info = maps
    h, w = mask.shape
    rng = np.random.default_rng(0)
    codes = rng.uniform(0, 1, size=(48, h, w)).astype(np.float16)  # as predict saves them: (2C, h, w)
    strip = viz.code_map_strip(mask, front, back, info, codes=codes)
    layout = viz.strip_layout(h, w)
    c = codes.astype(np.float64)
    for i in (0, 3, 7):
        back_tile = _tile(strip, layout, f"back_C{i + 1}", h, w)
        expected = np.round(np.stack([c[24 + i], c[32 + i], c[40 + i]], axis=-1) * 255).astype(np.uint8)
        np.testing.assert_array_equal(back_tile[mask], expected[mask])
    np.testing.assert_array_equal(viz.code_map_strip(mask, front, back, info, codes=np.moveaxis(codes, 0, -1)),
                                  strip)
    with pytest.raises(ValueError, match="codes"):
        viz.code_map_strip(mask, front, back, info, codes=codes[:10])
    cce = viz.code_map_strip(mask, front, back, info, scheme="cce")
    assert cce.shape[1] == 3 * w + 4 * viz.GAP
    cce_layout = viz.strip_layout(h, w, "cce")
    np.testing.assert_array_equal(_tile(cce, cce_layout, "front_C1", h, w), viz.coordinate_colours(front, info, mask))


def test_save_png_round_trip(tmp_path):
    rgb = np.zeros((5, 7, 3), np.uint8)
    rgb[..., 0] = 200
    rgb[2, 3] = (1, 2, 3)
    path = viz.save_png(tmp_path / "sub" / "x.png", rgb)
    back = cv2.imread(str(path), cv2.IMREAD_COLOR)[..., ::-1]
    np.testing.assert_array_equal(back, rgb)


def test_level_channels_and_tiles():
    # hcce, 8 levels: C = 24 channels per surface, [x1..x8, y1..y8, z1..z8]; back level 3 = 24 + (2, 10, 18)
    assert viz.level_channels(1, 2, "hcce", 8) == [26, 34, 42]
    assert viz.level_channels(0, 0, "cce", 8) == [0, 1, 2] and viz.level_channels(1, 0, "cce", 8) == [3, 4, 5]
    with pytest.raises(ValueError, match="level"):
        viz.level_channels(0, 8, "hcce", 8)
    codes = np.zeros((2, 3, 48))
    codes[..., [26, 34, 42]] = [1.0, 0.5, 0.0]
    mask = np.array([[True, False, True], [True, True, False]])
    tile = viz.level_rgb(codes, 1, 2, "hcce", 8, mask)
    assert tile[0, 0].tolist() == [255, 128, 0] and tile[0, 1].tolist() == [0, 0, 0]
