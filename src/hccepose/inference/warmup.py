"""Compile the numba kernels ahead of the first real use (``hccepose warmup``, part of the README's install).

numba compiles a kernel at its first call and, with ``cache=True`` (every kernel of this package), writes the
machine code to its cache: the package's ``__pycache__``, or ``NUMBA_CACHE_DIR``, or the user's cache directory
when the package folder is read-only. Later processes load it instead of compiling. Without this step the first
``predict`` of a fresh install spends most of its time compiling the PnP kernels (``benchmarks/cold_start.py``
measures both).

:func:`compile_kernels` runs the code paths on a small rendered box (the renderer: synthetic data and training
labels; the PnP for every strategy, scoring and refinement error; the RGB-D path) with the argument types that
:class:`~hccepose.inference.estimator.Estimator`, ``synth`` and training pass, so every kernel signature they need
is compiled or loaded. :func:`kernel_signatures` lists what is compiled (the test that nothing is left to compile
for a prediction compares it before and after one).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import numpy as np

from hccepose.core.geometry import CropBox, crop_pixel_grid
from hccepose.core.model_info import ModelInfo
from hccepose.mesh import Mesh
from hccepose.pnp.correspondences import STRATEGIES
from hccepose.pnp.refine import REFINE_ERRORS
from hccepose.pnp.solver import SCORINGS, solve_pose
from hccepose.render import render_labels, render_object, render_rgb, render_scene
from hccepose.rgbd import ModelSurface, check_depth, solve_pose_rgbd

#: What :func:`compile_kernels` can compile.
PARTS = ("render", "pnp", "rgbd")

_SIZE = 64  # the rendered image and the crop's output side (pixels)


def _box_mesh(size: tuple[float, float, float] = (80.0, 50.0, 30.0)) -> Mesh:
    """A coloured box centred at the origin (mm): 8 corners, 12 outward triangles."""
    half = np.asarray(size) / 2
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * half
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    colours = (corners / half * 100 + 128).astype(np.uint8)
    return Mesh(corners, faces, vertex_colors=colours, name="warmup box")


def _scene() -> dict:
    """The box 400 mm in front of a camera whose 64 x 64 image it fills, turned so that three faces show."""
    mesh = _box_mesh()
    K = np.array([[300.0, 0.0, _SIZE / 2], [0.0, 300.0, _SIZE / 2], [0.0, 0.0, 1.0]])
    a, b = np.deg2rad(35.0), np.deg2rad(25.0)
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    return {"mesh": mesh, "K": K, "R": Ry @ Rx, "t": np.array([0.0, 0.0, 400.0])}


def _warm_render(scene: dict) -> None:
    mesh, K, R, t = scene["mesh"], scene["K"], scene["R"], scene["t"]
    render_object(mesh, K, R, t, _SIZE, _SIZE)
    render_scene([mesh, mesh], [(R, t), (R, t + np.array([20.0, 0.0, 50.0]))], K, _SIZE, _SIZE)
    render_rgb([mesh], [(R, t)], K, _SIZE, _SIZE, rng=0)
    info = ModelInfo.from_dict({"diameter": float(np.linalg.norm([80.0, 50.0, 30.0])), "min_x": -40.0,
                                "min_y": -25.0, "min_z": -15.0, "size_x": 80.0, "size_y": 50.0, "size_z": 30.0})
    render_labels(mesh, info, K, R, t, CropBox(_SIZE / 2, _SIZE / 2, float(_SIZE)), _SIZE // 2)


def _crop_inputs(scene: dict) -> tuple[np.ndarray, ...]:
    """mask, front, back (float32, as decoded), pixel grid and K of the rendered box, the estimator's types."""
    obj = render_object(scene["mesh"], scene["K"], scene["R"], scene["t"], _SIZE, _SIZE)
    xyz = np.stack([obj.front_xyz, obj.back_xyz])[None].astype(np.float32)  # [B, 2, h, w, 3] as decoded
    grid = crop_pixel_grid(CropBox(_SIZE / 2, _SIZE / 2, float(_SIZE)), _SIZE)
    return obj.mask, xyz[:, 0][0], xyz[:, 1][0], grid, scene["K"], obj.front_depth


def _warm_pnp(scene: dict) -> None:
    mask, front, back, grid, K, _ = _crop_inputs(scene)
    for strategy in STRATEGIES:
        for scoring in SCORINGS:
            for error in REFINE_ERRORS:
                solve_pose(mask, front, back, grid, K, strategy=strategy, iterations=30, rng=0, scoring=scoring,
                           refine_error=error)


def _warm_rgbd(scene: dict) -> None:
    mask, front, back, grid, K, depth = _crop_inputs(scene)
    pnp = solve_pose(mask, front, back, grid, K, iterations=30, rng=0)
    depth = check_depth(depth, depth.shape, "warmup depth")
    diameter = float(np.linalg.norm([80.0, 50.0, 30.0]))
    for surface in (ModelSurface.from_mesh(scene["mesh"]), None):
        solve_pose_rgbd(mask, front, grid, K, depth, diameter, pnp.R, pnp.t, pnp.success, 2.0, surface=surface,
                        rng=0, image_mask=mask)


_WARMERS: dict[str, Callable[[dict], None]] = {"render": _warm_render, "pnp": _warm_pnp, "rgbd": _warm_rgbd}


def compile_kernels(parts: tuple[str, ...] = PARTS,
                    on_part: Callable[[int, str, float | None], None] | None = None) -> dict[str, float]:
    """Compile (or load from numba's cache) the kernels of ``parts`` (of :data:`PARTS`); seconds per part.
    ``on_part(index, part, seconds)`` is called before each part (seconds None) and after it (its seconds), so a
    caller can show progress. ValueError naming an unknown part."""
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        raise ValueError(f"unknown part(s) {unknown}; choose from {list(PARTS)}")
    scene = _scene()
    seconds = {}
    for i, part in enumerate(parts):
        if on_part is not None:
            on_part(i, part, None)
        t0 = time.perf_counter()
        _WARMERS[part](scene)
        seconds[part] = round(time.perf_counter() - t0, 2)
        if on_part is not None:
            on_part(i, part, seconds[part])
    return seconds


def kernel_signatures() -> dict[str, set[str]]:
    """The signatures compiled (or loaded) so far of every numba kernel in the loaded hccepose modules."""
    from numba.core.registry import CPUDispatcher

    out: dict[str, set[str]] = {}
    for name, module in list(sys.modules.items()):
        if not name.startswith("hccepose.") or module is None:
            continue
        for attr, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.__module__ == name:
                out[f"{name}.{attr}"] = {str(s) for s in value.signatures}
    return out
