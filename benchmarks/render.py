"""Renderer speed: median milliseconds of front+back+xyz+mask labels of a 20k-face mesh at 640x480 and for a
128x128 crop, and of a shaded, supersampled 640x480 RGB scene of three objects (~20k faces in all). The
baseline, measured in the same run on the same inputs, is a vectorised numpy rasteriser (same maths: candidate
(triangle, pixel) pairs from each triangle's pixel box, edge functions, perspective-correct depth, per-pixel
nearest/farthest by sorting); its maps are also compared with ours (depth difference, mask mismatches).
Prints one JSON object.

    python benchmarks/render.py [--repeats 30]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import trimesh

from hccepose.core.geometry import CropBox, crop_camera, rotation_about_axis, square_crop
from hccepose.mesh import Mesh
from hccepose.render import render_labels, render_object, render_rgb, render_scene

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])  # LM-like camera
W, H = 640, 480


def torus_mesh(major_sections: int = 128, minor_sections: int = 80) -> Mesh:
    tm = trimesh.creation.torus(major_radius=55.0, minor_radius=20.0, major_sections=major_sections,
                                minor_sections=minor_sections)
    return Mesh(tm.vertices, tm.faces, name="torus")


def numpy_labels(mesh: Mesh, K: np.ndarray, R: np.ndarray, t: np.ndarray, width: int, height: int):
    """Baseline: the same front/back rasterisation written with vectorised numpy."""
    V = mesh.vertices @ R.T + t
    uvw = V @ K.T
    uv = uvw[:, :2] / uvw[:, 2:]
    F = mesh.faces
    tu, tv, tz = uv[F, 0], uv[F, 1], V[F, 2]
    i0 = np.clip(np.ceil(tu.min(1)), 0, width).astype(np.int64)
    i1 = np.clip(np.floor(tu.max(1)), -1, width - 1).astype(np.int64)
    j0 = np.clip(np.ceil(tv.min(1)), 0, height).astype(np.int64)
    j1 = np.clip(np.floor(tv.max(1)), -1, height - 1).astype(np.int64)
    nx, ny = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    count = nx * ny
    f = np.repeat(np.arange(len(F)), count)
    local = np.arange(len(f)) - np.repeat(np.cumsum(count) - count, count)
    x = (i0[f] + local % nx[f]).astype(np.float64)
    y = (j0[f] + local // nx[f]).astype(np.float64)
    a, b, c = tu[f], tv[f], tz[f]
    area = (a[:, 1] - a[:, 0]) * (b[:, 2] - b[:, 0]) - (b[:, 1] - b[:, 0]) * (a[:, 2] - a[:, 0])
    w = np.stack([(a[:, (k + 1) % 3] - x) * (b[:, (k + 2) % 3] - y) - (b[:, (k + 1) % 3] - y) * (a[:, (k + 2) % 3] - x)
                  for k in range(3)], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = w / area[:, None]
    inside = np.all(lam >= -1e-9, axis=1) & (area != 0)
    lam, c, f, pix = lam[inside], c[inside], f[inside], (y[inside] * width + x[inside]).astype(np.int64)
    q = lam / c
    z = 1.0 / q.sum(1)
    bary = q * z[:, None]
    order = np.lexsort((z, pix))
    pix_s = pix[order]
    first = np.flatnonzero(np.r_[True, pix_s[1:] != pix_s[:-1]])
    last = np.r_[first[1:] - 1, len(pix_s) - 1]
    out = {}
    for name, sel in (("front", order[first]), ("back", order[last])):
        xyz = np.zeros((height * width, 3), np.float32)
        depth = np.zeros(height * width, np.float32)
        xyz[pix[sel]] = np.einsum("nk,nkd->nd", bary[sel], mesh.vertices[F[f[sel]]])
        depth[pix[sel]] = z[sel]
        out[name] = (xyz.reshape(height, width, 3), depth.reshape(height, width))
    mask = np.zeros(height * width, bool)
    mask[pix] = True
    return mask.reshape(height, width), out


def median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return round(1000.0 * float(np.median(times)), 2)


def compare(ours, mask, maps) -> dict:
    both = ours.mask & mask
    return {
        "mask_mismatch_px": int((ours.mask != mask).sum()),
        "max_front_depth_diff_mm": float(np.abs(ours.front_depth - maps["front"][1])[both].max()),
        "max_back_depth_diff_mm": float(np.abs(ours.back_depth - maps["back"][1])[both].max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    rep = args.repeats

    mesh = torus_mesh()
    R = rotation_about_axis([1.0, 0.4, 0.2], 1.0)
    t = np.array([20.0, -10.0, 400.0])  # about 210 px across
    t0 = time.perf_counter()
    full = render_object(mesh, K, R, t, W, H)  # compiles, or loads the numba cache
    first_call_s = time.perf_counter() - t0
    ys, xs = np.nonzero(full.mask)
    box = (xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min())
    crop: CropBox = square_crop(box, 1.5)
    K_crop = crop_camera(K, crop, 128)
    res: dict = {"mesh_faces": int(len(mesh.faces)), "object_px_640x480": int(full.mask.sum()),
                 "first_call_s": round(first_call_s, 2), "cpu_count": os.cpu_count()}

    res["labels_640x480_ms"] = median_ms(lambda: render_object(mesh, K, R, t, W, H), rep)
    res["labels_640x480_numpy_baseline_ms"] = median_ms(lambda: numpy_labels(mesh, K, R, t, W, H), max(3, rep // 6))
    res["labels_128_ms"] = median_ms(lambda: render_labels(mesh, None, K, R, t, crop, 128), rep)
    res["labels_128_numpy_baseline_ms"] = median_ms(lambda: numpy_labels(mesh, K_crop, R, t, 128, 128),
                                                    max(3, rep // 3))
    res["speedup_640x480"] = round(res["labels_640x480_numpy_baseline_ms"] / res["labels_640x480_ms"], 1)
    res["speedup_128"] = round(res["labels_128_numpy_baseline_ms"] / res["labels_128_ms"], 1)
    res["agreement_640x480"] = compare(full, *numpy_labels(mesh, K, R, t, W, H))
    res["agreement_128"] = compare(render_object(mesh, K_crop, R, t, 128, 128),
                                   *numpy_labels(mesh, K_crop, R, t, 128, 128))

    # RGB scene: sphere (vertex colours) + torus + textured box, ~20k faces, over a noise background
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=45.0)
    sph = Mesh(sphere.vertices, sphere.faces, vertex_colors=(127 + 127 * sphere.vertices / 45.0).astype(np.uint8))
    tor = torus_mesh(112, 64)
    bx = trimesh.creation.box((70.0, 50.0, 40.0)).subdivide().subdivide()
    tex = (np.random.default_rng(0).random((64, 64, 3)) * 255).astype(np.uint8)
    uvs = (bx.vertices[:, :2] - bx.vertices[:, :2].min(0)) / np.ptp(bx.vertices[:, :2], axis=0)
    boxm = Mesh(bx.vertices, bx.faces, uv=uvs, texture=tex)
    meshes = [sph, tor, boxm]
    poses = [(np.eye(3), np.array([-90.0, 10.0, 650.0])),
             (rotation_about_axis([1.0, 0.0, 0.0], 1.1), np.array([40.0, 30.0, 700.0])),
             (rotation_about_axis([0.3, 1.0, 0.2], 0.7), np.array([60.0, -90.0, 600.0]))]
    bg = (np.random.default_rng(1).random((H, W, 3)) * 255).astype(np.uint8)
    render_rgb(meshes, poses, K, W, H, background=bg, rng=0)  # compile / load cache
    res["rgb_scene_faces"] = int(sum(len(m.faces) for m in meshes))
    res["rgb_640x480_ss2_ms"] = median_ms(lambda: render_rgb(meshes, poses, K, W, H, background=bg, rng=0),
                                          max(3, rep // 3))
    res["rgb_640x480_ss1_ms"] = median_ms(
        lambda: render_rgb(meshes, poses, K, W, H, background=bg, rng=0, supersample=1), max(3, rep // 3))
    res["scene_depth_masks_640x480_ms"] = median_ms(lambda: render_scene(meshes, poses, K, W, H), max(3, rep // 3))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
