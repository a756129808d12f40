"""Built-in objects: coloured, closed meshes made in code (mm, centred at the bounding-box centre), with their
models_info symmetries. The demo and the tests use them; no files are needed.

- ``drill`` (the default): asymmetric; a box body, a cylinder barrel, a cylinder handle and a sphere,
  overlapping (rays cross several surfaces), coloured per part with a position gradient.
- ``block``: a box with two knobs on top; one discrete symmetry (180 degrees about z).
- ``cup``: a thick-walled cup without handle; continuous symmetry about z.
- ``can``: a cylinder with bevelled rims; continuous symmetry about z and a 180-degree flip about x.

Shape helpers for tests and other modules: ``lathe_mesh`` (surface of revolution about z), ``sphere_mesh``,
``cylinder_mesh``, ``box_mesh`` and ``combine`` (several closed parts in one mesh).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hccepose.core.geometry import rotation_about_axis
from hccepose.core.model_info import ModelInfo
from hccepose.mesh import Mesh, centred, compute_model_info, shift_symmetries

DEFAULT_OBJECT = "drill"
_Z_AXIS = {"axis": (0.0, 0.0, 1.0), "offset": (0.0, 0.0, 0.0)}  # BOP symmetries_continuous entry

def _colors(color, vertices: np.ndarray) -> np.ndarray | None:
    """Vertex colours from None, one RGB colour or a function of the vertices -> (N, 3) in [0, 255]."""
    if color is None:
        return None
    c = color(vertices) if callable(color) else np.broadcast_to(np.asarray(color, dtype=np.float64), vertices.shape)
    return np.clip(np.round(c), 0, 255).astype(np.uint8)


def _orient_outward(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Flip the winding of a closed, consistently wound surface if its signed volume is negative."""
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    volume = np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() / 6.0
    return faces if volume > 0 else faces[:, ::-1].copy()


def lathe_mesh(profile_rz: np.ndarray, segments: int = 64, ring_colors: np.ndarray | None = None,
               name: str = "lathe") -> Mesh:
    """A closed surface of revolution about the z axis from a profile polyline of (r, z) points that starts
    and ends on the axis (r = 0) with r > 0 in between. Vertices sit at angles 2*pi*k/segments, so the vertex
    set is invariant under those rotations (and under y -> -y). ``ring_colors`` (len(profile), 3) colours
    each profile point's ring (rotationally invariant colours)."""
    prof = np.asarray(profile_rz, dtype=np.float64)
    if prof.ndim != 2 or prof.shape[1] != 2 or len(prof) < 3:
        raise ValueError(f"lathe_mesh: profile must be (K >= 3, 2) points (r, z), got {prof.shape}")
    if prof[0, 0] != 0 or prof[-1, 0] != 0 or np.any(prof[1:-1, 0] <= 0):
        raise ValueError("lathe_mesh: the profile must start and end on the axis (r = 0) with r > 0 in between")
    if segments < 3:
        raise ValueError(f"lathe_mesh: segments must be >= 3, got {segments}")
    rings = prof[1:-1]
    nr, s = len(rings), segments
    ang = 2.0 * np.pi * np.arange(s) / s
    ring_xyz = np.stack([rings[:, :1] * np.cos(ang), rings[:, :1] * np.sin(ang),
                         np.broadcast_to(rings[:, 1:], (nr, s))], axis=-1).reshape(-1, 3)
    vertices = np.concatenate([[[0.0, 0.0, prof[0, 1]]], ring_xyz, [[0.0, 0.0, prof[-1, 1]]]])
    top = len(vertices) - 1
    k = np.arange(s)
    k1 = (k + 1) % s
    ring = 1 + np.arange(nr)[:, None] * s  # first vertex of each ring
    a, b = (ring[:-1] + k).reshape(-1), (ring[:-1] + k1).reshape(-1)
    c, d = (ring[1:] + k1).reshape(-1), (ring[1:] + k).reshape(-1)
    faces = np.concatenate([
        np.stack([np.zeros(s, dtype=np.int64), 1 + k1, 1 + k], axis=1),
        np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1),
        np.stack([np.full(s, top), ring[-1] + k, ring[-1] + k1], axis=1),
    ])
    colors = None
    if ring_colors is not None:
        rc = np.asarray(ring_colors, dtype=np.float64)
        colors = _colors(np.concatenate([rc[:1], np.repeat(rc[1:-1], s, axis=0), rc[-1:]]), vertices)
    return Mesh(vertices, _orient_outward(vertices, faces), colors, name=name)


def sphere_mesh(radius: float, rings: int = 16, segments: int = 32, centre=(0.0, 0.0, 0.0), color=None,
                name: str = "sphere") -> Mesh:
    """A closed UV sphere (poles on z) of ``2 * segments * (rings - 1)`` faces; ``color``: one RGB colour,
    a function of the vertices -> (N, 3), or None."""
    theta = np.linspace(0.0, np.pi, rings + 1)
    profile = np.stack([radius * np.sin(theta), -radius * np.cos(theta)], axis=1)
    profile[[0, -1], 0] = 0.0
    m = lathe_mesh(profile, segments, name=name).transformed(np.eye(3), centre)
    m.vertex_colors = _colors(color, m.vertices)
    return m


def cylinder_mesh(radius: float, height: float, segments: int = 48, bevel: float = 0.0, color=None,
                  name: str = "cylinder") -> Mesh:
    """A closed cylinder about z, centred at the origin, optionally with bevelled rims of size ``bevel``."""
    h = height / 2.0
    if bevel > 0:
        profile = [(0, -h), (radius - bevel, -h), (radius, -h + bevel), (radius, h - bevel), (radius - bevel, h),
                   (0, h)]
    else:
        profile = [(0, -h), (radius, -h), (radius, h), (0, h)]
    m = lathe_mesh(np.array(profile, dtype=np.float64), segments, name=name)
    m.vertex_colors = _colors(color, m.vertices)
    return m


def box_mesh(size, divisions=None, centre=(0.0, 0.0, 0.0), color=None, name: str = "box",
             cell: float = 10.0) -> Mesh:
    """A closed box of ``size`` (3,) mm centred at ``centre``, each side a grid of quads (``divisions`` (3,)
    per axis; default about ``cell`` mm per quad), so that colour functions are sampled densely."""
    size = np.asarray(size, dtype=np.float64)
    n = (np.maximum(1, np.round(size / cell)).astype(np.int64) if divisions is None
         else np.broadcast_to(np.asarray(divisions, dtype=np.int64), (3,)))
    corners, quads = [], []
    for axis in range(3):
        u, w = [a for a in range(3) if a != axis]
        iu, iw = np.meshgrid(np.arange(n[u] + 1), np.arange(n[w] + 1), indexing="ij")
        for side in (0, n[axis]):
            lattice = np.zeros((n[u] + 1, n[w] + 1, 3), dtype=np.int64)
            lattice[..., axis], lattice[..., u], lattice[..., w] = side, iu, iw
            base = sum(len(c) for c in corners)
            corners.append(lattice.reshape(-1, 3))
            idx = base + np.arange(lattice.shape[0] * lattice.shape[1]).reshape(lattice.shape[:2])
            q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
            quads.append(q)
    lattice = np.concatenate(corners)
    unique, inverse = np.unique(lattice, axis=0, return_inverse=True)
    quads = inverse.reshape(-1)[np.concatenate(quads)]
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    local = (unique / n - 0.5) * size
    v0, v1, v2 = (local[faces[:, k]] for k in range(3))
    inward = np.einsum("ij,ij->i", np.cross(v1 - v0, v2 - v0), v0 + v1 + v2) < 0  # convex, centred: outward
    faces[inward] = faces[inward][:, ::-1]
    vertices = local + np.asarray(centre, dtype=np.float64)
    return Mesh(vertices, faces, _colors(color, vertices), name=name)


def combine(parts: list[Mesh], name: str = "") -> Mesh:
    """Several meshes as one (vertex and face lists concatenated; closed parts stay closed and may overlap).
    Either all parts have vertex colours or none."""
    if not parts:
        raise ValueError("combine: no parts")
    if len({p.vertex_colors is None for p in parts}) > 1:
        raise ValueError("combine: either all parts have vertex colours or none")
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    colors = None if parts[0].vertex_colors is None else np.concatenate([p.vertex_colors for p in parts])
    return Mesh(np.concatenate([p.vertices for p in parts]),
                np.concatenate([p.faces + o for p, o in zip(parts, offsets)]), colors, name=name)


def _rotation(axis, angle_deg: float) -> np.ndarray:
    R = rotation_about_axis(axis, np.deg2rad(angle_deg))
    R[np.abs(R) < 1e-12] = 0.0  # exact zeros for quarter turns (clean models_info.json)
    return R


def _rigid(R: np.ndarray, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _finish(mesh: Mesh, discrete=(), continuous=()) -> tuple[Mesh, ModelInfo]:
    """Centre the mesh at its bounding-box centre and move the symmetries (given in the build frame) with it."""
    mesh, offset = centred(mesh)
    disc, cont = shift_symmetries(discrete, continuous, offset)
    return mesh, compute_model_info(mesh, disc, cont)


def _gradient(lo, hi, base, mix: float = 0.45) -> Callable[[np.ndarray], np.ndarray]:
    """A part colour: ``base`` blended with a per-axis position gradient (x -> red, y -> green, z -> blue)
    over the box [lo, hi], so every side of the object looks different."""
    lo, hi, base = (np.asarray(a, dtype=np.float64) for a in (lo, hi, base))
    return lambda v: (1 - mix) * base + mix * 255.0 * (v - lo) / (hi - lo)


def drill() -> tuple[Mesh, ModelInfo]:
    """Asymmetric drill-like compound of overlapping box, cylinders and sphere.

    About 132 mm diameter: body box, barrel, tilted handle and an off-side sphere; no symmetries."""
    lo, hi = np.array([-55.0, -20.0, -75.0]), np.array([75.0, 30.0, 38.0])
    body = box_mesh((78, 38, 44), color=_gradient(lo, hi, (220, 90, 40)), name="body")
    barrel = cylinder_mesh(10, 44, segments=40, bevel=2, color=None, name="barrel")
    barrel = barrel.transformed(_rotation((0, 1, 0), 90), (54, 0, 8))
    barrel.vertex_colors = _colors(_gradient(lo, hi, (90, 110, 200)), barrel.vertices)
    handle = cylinder_mesh(12, 60, segments=40, bevel=3, name="handle")
    handle = handle.transformed(_rotation((0, 1, 0), -12), (-16, 0, -44))
    handle.vertex_colors = _colors(_gradient(lo, hi, (40, 150, 60)), handle.vertices)
    knob = sphere_mesh(17, centre=(-36, 12, 20), color=_gradient(lo, hi, (240, 220, 40)), name="knob")
    return _finish(combine([body, barrel, handle, knob], name="drill"))


def block() -> tuple[Mesh, ModelInfo]:
    """A box with two knobs on top, symmetric under a 180-degree turn about z.

    About 135 mm diameter; no other symmetry; colours are functions of (z, |x|, x*y), invariant under the turn."""
    def color(v: np.ndarray) -> np.ndarray:
        x, y, z = v.T
        return np.stack([70 + 150 * (z + 20) / 52, 120 + 90 * np.cos(np.pi * x / 60),
                         128 + 110 * np.tanh(x * y / 600)], axis=1)

    body = box_mesh((116, 56, 40), color=color, name="body")
    knobs = [cylinder_mesh(10, 14, segments=32, bevel=2, name="knob").transformed(np.eye(3), (sx, 0, 25))
             for sx in (-34, 34)]
    for k in knobs:
        k.vertex_colors = _colors(color, k.vertices)
    return _finish(combine([body, *knobs], name="block"), discrete=[_rigid(_rotation((0, 0, 1), 180))])


def cup() -> tuple[Mesh, ModelInfo]:
    """A thick-walled cup without handle, continuously symmetric about z.

    About 117 mm diameter; outside a blue-to-white gradient with height, inside orange."""
    profile = np.array([(0, 0), (30, 0), (36, 2), (38, 8), (40, 45), (43, 88), (40, 90), (37, 86), (34, 45),
                        (31, 14), (26, 9), (0, 8)], dtype=np.float64)
    outer = np.array([40, 80, 200], dtype=np.float64)
    colors = [outer + (255 - outer) * z / 90 for _, z in profile[:7]]
    colors += [(235, 140, 40)] * (len(profile) - 7)
    return _finish(lathe_mesh(profile, 64, np.array(colors), name="cup"), continuous=[_Z_AXIS])


def can() -> tuple[Mesh, ModelInfo]:
    """A closed can, continuously symmetric about z, with a 180-degree flip about x.

    About 117 mm diameter, bevelled rims; colours depend on |z| only (silver rims, red label, white stripe)."""
    h = 50.0
    z = np.array([-h, -h, -h + 3, -32, -30, -8, -6, 6, 8, 30, 32, h - 3, h, h])
    r = np.array([0, 30, 33, 33, 33, 33, 33, 33, 33, 33, 33, 33, 30, 0], dtype=np.float64)
    band = np.abs(z)
    colors = np.where((band < 31)[:, None], np.where((band < 7)[:, None], [240, 240, 235], [200, 30, 40]),
                      [170, 170, 180])
    colors[r == 0] = (110, 110, 120)  # darker lid centres
    mesh = lathe_mesh(np.stack([r, z], axis=1), 64, colors, name="can")
    return _finish(mesh, discrete=[_rigid(_rotation((1, 0, 0), 180))], continuous=[_Z_AXIS])


BUILTIN_OBJECTS: dict[str, Callable[[], tuple[Mesh, ModelInfo]]] = {
    "drill": drill,
    "block": block,
    "cup": cup,
    "can": can,
}


def builtin_object(name: str = DEFAULT_OBJECT) -> tuple[Mesh, ModelInfo]:
    """A built-in object by name: (centred mesh in mm with vertex colours, its ModelInfo). Fresh arrays on
    every call."""
    if name not in BUILTIN_OBJECTS:
        raise ValueError(f"unknown built-in object {name!r}; choose from {', '.join(BUILTIN_OBJECTS)}")
    return BUILTIN_OBJECTS[name]()


def describe(name: str) -> str:
    """One line about a built-in object (its builder's first docstring line)."""
    return (BUILTIN_OBJECTS[name].__doc__ or "").strip().splitlines()[0]
