"""Meshes: the in-memory record every module uses (vertices in mm, model frame), file I/O (PLY/OBJ/STL via
trimesh, PLY out), centring at the bounding-box centre, the exact diameter, models_info and BOP ``models/``
folders."""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from hccepose.core.geometry import rotation_problem
from hccepose.core.io import atomic_write
from hccepose.core.model_info import ContinuousSymmetry, ModelInfo

log = logging.getLogger(__name__)

MESH_EXTENSIONS = (".ply", ".obj", ".stl")


class MeshError(ValueError):
    """A mesh file or mesh record that cannot be used (the message names the file or mesh)."""


@dataclass
class Mesh:
    """A triangle mesh in the model frame (mm). Colours are RGB uint8 per vertex, or a texture image with
    per-vertex uv coordinates (u right, v up, as in PLY/OBJ)."""

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None = None
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    name: str = ""

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        label = f"mesh {self.name!r}" if self.name else "mesh"
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or len(self.vertices) == 0:
            raise ValueError(f"{label}: vertices must have shape (N, 3) with N > 0, got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise ValueError(f"{label}: needs at least one triangle face, got faces of shape {self.faces.shape}")
        if not np.all(np.isfinite(self.vertices)):
            raise ValueError(f"{label}: vertices contain NaN or inf")
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise ValueError(f"{label}: face indices out of range [0, {len(self.vertices)})")
        if self.vertex_colors is not None:
            self.vertex_colors = np.ascontiguousarray(self.vertex_colors, dtype=np.uint8)
            if self.vertex_colors.shape != self.vertices.shape:
                raise ValueError(f"{label}: vertex_colors must have shape {self.vertices.shape}")
        if (self.uv is None) != (self.texture is None):
            raise ValueError(f"{label}: uv and texture must be given together")
        if self.uv is not None:
            self.uv = np.ascontiguousarray(self.uv, dtype=np.float64)
            if self.uv.shape != (len(self.vertices), 2):
                raise ValueError(f"{label}: uv must have shape ({len(self.vertices)}, 2)")
        if self.texture is not None:
            self.texture = np.ascontiguousarray(self.texture, dtype=np.uint8)
            if self.texture.ndim != 3 or self.texture.shape[2] != 3 or min(self.texture.shape[:2]) == 0:
                raise ValueError(f"{label}: texture must be an RGB image (H, W, 3), got {self.texture.shape}")

    def transformed(self, R: np.ndarray, t: np.ndarray) -> Mesh:
        """A copy with vertices ``R @ x + t`` (colours, uv and texture kept)."""
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64).reshape(3)
        return Mesh(self.vertices @ R.T + t, self.faces.copy(), _copy(self.vertex_colors), _copy(self.uv),
                    _copy(self.texture), self.name)


def _copy(a: np.ndarray | None) -> np.ndarray | None:
    return None if a is None else a.copy()


# ---------------------------------------------------------------------------------------------- file I/O


def load_mesh(path: str | Path, scale: float = 1.0) -> Mesh:
    """Read a PLY, OBJ or STL file as one triangle mesh (a multi-part file is merged). Vertex colours and
    textures (per-vertex uv + RGB image) are kept; face colours become vertex colours. ``scale`` multiplies
    the vertices (e.g. 1000 for a file in metres, to get mm)."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    ext = path.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise MeshError(f"{path}: unsupported mesh format {ext!r} (expected one of {', '.join(MESH_EXTENSIONS)})")
    if not (np.isfinite(scale) and scale > 0):
        raise MeshError(f"{path}: scale must be a positive number, got {scale}")
    kwargs = {}
    if ext == ".ply" and _ply_has_vertex_uv(path):
        kwargs["fix_texture"] = False  # uv stored per vertex: keep the file's vertex order
    try:
        tm = trimesh.load(str(path), force="mesh", process=False, **kwargs)
    except Exception as e:  # trimesh raises many kinds of errors for malformed files
        raise MeshError(f"{path}: cannot read mesh: {e}") from e
    if not isinstance(tm, trimesh.Trimesh) or len(getattr(tm, "faces", ())) == 0:
        raise MeshError(f"{path}: the file holds no triangle faces (a point cloud?); a mesh is needed")
    if ext == ".stl":
        tm.merge_vertices()  # STL stores each triangle's corners separately
    vertices = np.asarray(tm.vertices, dtype=np.float64) * scale
    faces = np.asarray(tm.faces, dtype=np.int64)
    colors, uv, texture = _read_visuals(tm, path)
    try:
        return Mesh(vertices, faces, colors, uv, texture, name=path.stem)
    except ValueError as e:
        raise MeshError(f"{path}: {e}") from e


def _ply_has_vertex_uv(path: Path) -> bool:
    """Whether a PLY header declares texture coordinates on the vertex element (not per face)."""
    with open(path, "rb") as f:
        head = f.read(65536)
    header = head.split(b"end_header", 1)[0].decode("latin-1").lower()
    element, vertex_props, face_props = "", set(), set()
    for line in header.splitlines():
        words = line.split()
        if words[:1] == ["element"] and len(words) > 1:
            element = words[1]
        elif words[:1] == ["property"] and len(words) > 1:
            (vertex_props if element == "vertex" else face_props if element == "face" else set()).add(words[-1])
    has_uv = any({u, v} <= vertex_props for u, v in (("texture_u", "texture_v"), ("u", "v"), ("s", "t")))
    return has_uv and "texcoord" not in face_props


def _read_visuals(tm, path: Path) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """(vertex_colors, uv, texture) of a trimesh mesh; PLY vertex colours are read from the raw elements so
    that a textured PLY keeps them too."""
    n = len(tm.vertices)
    colors = None
    raw = tm.metadata.get("_ply_raw", {}).get("vertex", {}).get("data") if isinstance(tm.metadata, dict) else None
    names = set(raw.keys()) if isinstance(raw, dict) else set(getattr(getattr(raw, "dtype", None), "names", None) or ())
    if {"red", "green", "blue"} <= names and len(raw["red"]) == n:
        colors = np.stack([np.asarray(raw[c]).reshape(-1) for c in ("red", "green", "blue")], axis=1)
        if colors.dtype != np.uint8:  # some writers store float colours in [0, 1]
            colors = np.clip(np.round(colors * (255.0 if colors.max() <= 1.0 else 1.0)), 0, 255)
    uv = texture = None
    kind = tm.visual.kind
    if kind == "texture":
        image = _texture_image(tm.visual.material)
        if image is not None and tm.visual.uv is not None and len(tm.visual.uv) == n:
            uv, texture = np.asarray(tm.visual.uv, dtype=np.float64), image
        elif colors is None:
            log.warning("%s: texture coordinates without a readable texture image (missing or unreadable "
                        "texture file?); using material colours", path)
            try:
                colors = np.asarray(tm.visual.to_color().vertex_colors)[:, :3]
            except (TypeError, ValueError, AttributeError, IndexError):  # trimesh without a material colour
                log.warning("%s: no material colour either; the mesh is left uncoloured", path)
                colors = None
    elif kind in ("vertex", "face") and colors is None:
        colors = np.asarray(tm.visual.vertex_colors)[:, :3]
    return colors, uv, texture


def _texture_image(material) -> np.ndarray | None:
    image = getattr(material, "image", None)
    if image is None:
        image = getattr(material, "baseColorTexture", None)
    if image is None:
        return None
    return np.asarray(image.convert("RGB"), dtype=np.uint8)


def save_mesh(mesh: Mesh, path: str | Path, binary: bool = True) -> None:
    """Write ``mesh`` as PLY (binary little-endian or ascii): vertices as double, vertex colours as
    ``red green blue`` uchar, uv as ``texture_u texture_v`` with the texture saved beside it as
    ``<stem>.png`` (``comment TextureFile``), faces as ``vertex_indices``; ``load_mesh`` reads it back equal."""
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise MeshError(f"{path}: save_mesh writes PLY only (use a .ply file name)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if mesh.vertex_colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if mesh.uv is not None:
        fields += [("texture_u", "<f8"), ("texture_v", "<f8")]
    vert = np.empty(len(mesh.vertices), dtype=fields)
    vert["x"], vert["y"], vert["z"] = mesh.vertices.T
    if mesh.vertex_colors is not None:
        vert["red"], vert["green"], vert["blue"] = mesh.vertex_colors.T
    header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0"]
    if mesh.texture is not None:
        texture_name = path.with_suffix(".png").name
        from PIL import Image

        texture = Image.fromarray(mesh.texture, mode="RGB")
        atomic_write(path.with_suffix(".png"), lambda tmp: texture.save(tmp, format="PNG"))
        header.append(f"comment TextureFile {texture_name}")
        vert["texture_u"], vert["texture_v"] = mesh.uv.T
    ply_types = {"<f8": "double", "u1": "uchar"}
    header.append(f"element vertex {len(vert)}")
    header += [f"property {ply_types[t]} {name}" for name, t in fields]
    header += [f"element face {len(mesh.faces)}", "property list uchar int vertex_indices", "end_header"]

    def writer(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            f.write(("\n".join(header) + "\n").encode("ascii"))
            if binary:
                face = np.empty(len(mesh.faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
                face["n"], face["v"] = 3, mesh.faces
                f.write(vert.tobytes())
                f.write(face.tobytes())
            else:
                fmt = {"<f8": "%.17g", "u1": "%d"}
                np.savetxt(f, vert, fmt=" ".join(fmt[t] for _, t in fields))
                np.savetxt(f, np.column_stack([np.full(len(mesh.faces), 3), mesh.faces]), fmt="%d")

    atomic_write(path, writer)


# ------------------------------------------------------------------------------------------ geometry


def centred(mesh: Mesh) -> tuple[Mesh, np.ndarray]:
    """The mesh moved so that its bounding-box centre is the origin (as BOP models are), and the offset
    (3,) that was subtracted: ``centred_vertices = vertices - offset``."""
    offset = (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0)) / 2.0
    return mesh.transformed(np.eye(3), -offset), offset


def diameter(vertices: np.ndarray) -> float:
    """The exact largest distance between two vertices (mm). The farthest pair lies on the convex hull, so
    only hull vertices are compared, in chunks and with a bounding-box pruning of far-apart cell pairs
    (memory stays O(n)); for flat or degenerate input where the hull fails, all vertices are compared."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"diameter: vertices must have shape (N, 3) with N > 0, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("diameter: vertices contain NaN or inf")
    points = np.unique(v, axis=0)
    if len(points) > 4:
        try:
            points = points[ConvexHull(points).vertices]
        except QhullError:
            log.debug("diameter: convex hull failed (flat or degenerate points); comparing all %d", len(points))
    return float(np.sqrt(_max_pair_sq(points)))


def _max_pair_sq(p: np.ndarray, leaf: int = 16, chunk_elems: int = 1 << 22) -> float:
    """Largest squared distance between two rows of ``p``, exactly, in O(n) memory. Points are binned into
    grid cells; cell i is compared with cell j >= i only if the largest distance between their bounding
    boxes can beat the best pair so far (first guess: two farthest-point sweeps). Blocks are scored with a
    matrix product; the block maxima are then recomputed exactly from coordinate differences."""
    n = len(p)
    if n < 2:
        return 0.0
    p = p - p.mean(axis=0)
    sq = (p**2).sum(axis=1)
    b = p[np.argmax(((p - p[np.argmax(sq)]) ** 2).sum(axis=1))]
    best = float(((p - b) ** 2).sum(axis=1).max())
    tol = 1e-9 * float(sq.max())  # far above the rounding error of |a|^2 + |b|^2 - 2 a.b, far below any gap
    g = min(64, max(1, int(np.sqrt(n / (4.0 * leaf)))))  # hull vertices lie on a surface: ~g^2 cells
    lo, hi = p.min(axis=0), p.max(axis=0)
    cell3 = np.minimum(((p - lo) / np.maximum(hi - lo, 1e-300) * g).astype(np.int64), g - 1)
    _, cell = np.unique(cell3 @ np.array([g * g, g, 1]), return_inverse=True)
    order = np.argsort(cell.reshape(-1), kind="stable")
    p, sq, cell = p[order], sq[order], cell.reshape(-1)[order]
    counts = np.bincount(cell)
    starts = np.concatenate([[0], np.cumsum(counts)])
    cmin = np.minimum.reduceat(p, starts[:-1], axis=0)
    cmax = np.maximum.reduceat(p, starts[:-1], axis=0)
    for i in range(len(counts)):
        span = np.maximum(np.abs(cmax[i] - cmin[i:]), np.abs(cmax[i:] - cmin[i]))
        far = np.zeros(len(counts), dtype=bool)
        far[i:] = (span**2).sum(axis=1) > best
        if not far.any():
            continue
        cols = np.repeat(far, counts)
        pc, sc = p[cols], sq[cols]
        rows = slice(starts[i], starts[i + 1])
        step = max(1, chunk_elems // len(pc))
        for s in range(starts[i], starts[i + 1], step):
            r = slice(s, min(s + step, rows.stop))
            d2 = sq[r, None] + sc[None] - 2.0 * (p[r] @ pc.T)
            if d2.max() > best - tol:
                ri, ci = np.nonzero(d2 > best - tol)
                exact = ((p[r][ri] - pc[ci]) ** 2).sum(axis=1)
                best = max(best, float(exact.max()))
    return best


def symmetry_error(vertices: np.ndarray, transform: np.ndarray) -> float:
    """How far a rigid transform (4x4, translation in mm) is from mapping the vertex set onto itself: the
    largest distance from a transformed vertex to its nearest original vertex (0 for an exact symmetry)."""
    v = np.asarray(vertices, dtype=np.float64)
    T = np.asarray(transform, dtype=np.float64).reshape(4, 4)
    d, _ = cKDTree(v).query(v @ T[:3, :3].T + T[:3, 3])
    return float(d.max())


# -------------------------------------------------------------------------------------- models_info


def _discrete_symmetry(s, index: int) -> np.ndarray:
    T = np.asarray(s, dtype=np.float64)
    if T.size != 16:
        raise ValueError(f"symmetries_discrete[{index}]: expected a 4x4 matrix (16 numbers), got shape {T.shape}")
    T = T.reshape(4, 4)
    problem = rotation_problem(T[:3, :3])
    if not np.all(np.isfinite(T)) or problem or not np.allclose(T[3], [0, 0, 0, 1]):
        what = f"its R is {problem}" if problem else "a rotation + translation with bottom row [0, 0, 0, 1]"
        raise ValueError(f"symmetries_discrete[{index}]: not a rigid transform ({what})")
    return T


def _continuous_symmetry(s, index: int) -> ContinuousSymmetry:
    if isinstance(s, ContinuousSymmetry):
        axis, offset = s.axis, s.offset
    elif isinstance(s, Mapping):
        axis, offset = s.get("axis"), s.get("offset", (0.0, 0.0, 0.0))
    else:
        axis, offset = s
    axis = np.asarray(axis, dtype=np.float64).reshape(-1)
    offset = np.asarray(offset, dtype=np.float64).reshape(-1)
    norm = np.linalg.norm(axis) if axis.shape == (3,) else 0.0
    if offset.shape != (3,) or not (np.isfinite(norm) and norm > 0) or not np.all(np.isfinite(offset)):
        raise ValueError(f"symmetries_continuous[{index}]: needs a non-zero 3-vector axis and a 3-vector offset")
    return ContinuousSymmetry(axis=axis / norm, offset=offset)


def compute_model_info(mesh: Mesh, symmetries_discrete: Iterable = (),
                       symmetries_continuous: Iterable = ()) -> ModelInfo:
    """models_info of a mesh: exact diameter, vertex bounding box (min_xyz, size_xyz), and the given
    symmetries (discrete: 4x4 or 16 numbers, translation in mm; continuous: ContinuousSymmetry, a BOP
    ``{"axis", "offset"}`` dict or an (axis, offset) pair), validated."""
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    return ModelInfo(
        diameter=diameter(mesh.vertices),
        min_xyz=lo,
        size_xyz=hi - lo,
        symmetries_discrete=[_discrete_symmetry(s, i) for i, s in enumerate(symmetries_discrete)],
        symmetries_continuous=[_continuous_symmetry(s, i) for i, s in enumerate(symmetries_continuous)],
    )


def shift_symmetries(symmetries_discrete: Iterable = (), symmetries_continuous: Iterable = (),
                     offset=(0.0, 0.0, 0.0), scale: float = 1.0) -> tuple[list[np.ndarray], list[ContinuousSymmetry]]:
    """Symmetries of a model that is scaled and then moved, ``x' = scale * x - offset`` (as ``load_mesh``
    with ``scale`` followed by ``centred``): a discrete (R, t) becomes (R, scale t + R o - o); a continuous
    axis keeps its direction and passes through the point of the moved axis closest to the origin."""
    o = np.asarray(offset, dtype=np.float64).reshape(3)
    disc = []
    for i, T in enumerate(symmetries_discrete):
        T = _discrete_symmetry(T, i).copy()
        T[:3, 3] = scale * T[:3, 3] + T[:3, :3] @ o - o
        T[:3, 3][np.abs(T[:3, 3]) < 1e-9 * max(1.0, float(np.abs(o).max()))] = 0.0
        disc.append(T)
    cont = []
    for i, sym in enumerate(symmetries_continuous):
        sym = _continuous_symmetry(sym, i)
        p = scale * sym.offset - o
        p = p - (p @ sym.axis) * sym.axis
        p[np.abs(p) < 1e-9 * max(1.0, float(np.abs(o).max()))] = 0.0
        cont.append(ContinuousSymmetry(axis=sym.axis, offset=p))
    return disc, cont



# ------------------------------------------------------------------------------------------ sanity checks

#: a diameter below this (mm) suggests a mesh in metres: the smallest BOP objects are ~30 mm across, so a
#: real object under 5 mm is implausible, while a 5-300 mm object written in metres measures 0.005-0.3
METRE_SCALE_DIAMETER_MM = 5.0
#: a bounding-box side below this share of the longest side makes the mesh flat: the normalised coordinate
#: of that axis is then mostly noise, and front and back surfaces nearly coincide
FLAT_SIDE_RATIO = 0.01
#: a share of zero-area faces above this marks the mesh degenerate (their normals and barycentrics are undefined)
DEGENERATE_FACE_SHARE = 0.01


def mesh_problems(mesh: Mesh) -> list[str]:
    """What makes a mesh a poor model for HccePose(BF), each with the measured reason: metre-scale (diameter
    under METRE_SCALE_DIAMETER_MM), flat (a box side under FLAT_SIDE_RATIO of the longest), degenerate
    (more than DEGENERATE_FACE_SHARE zero-area faces) and not watertight (the back surface, the farthest
    intersection along each ray, needs a closed mesh). Empty when none applies."""
    import trimesh

    problems = []
    v, f = mesh.vertices, mesh.faces
    d = diameter(v)
    if d < METRE_SCALE_DIAMETER_MM:
        problems.append(f"metre-scale? diameter {d:.4g} mm is under {METRE_SCALE_DIAMETER_MM:g} mm (a mesh in "
                        f"metres needs a scale of 1000)")
    size = v.max(0) - v.min(0)
    if size.max() > 0 and size.min() < FLAT_SIDE_RATIO * size.max():
        axis = "xyz"[int(np.argmin(size))]
        problems.append(f"flat: its {axis} side is {size.min():.4g} mm, {size.min() / size.max():.2%} of the "
                        f"longest side ({size.max():.4g} mm)")
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    zero = int(np.count_nonzero(area <= 1e-12 * max(d, 1e-9) ** 2))
    if zero > DEGENERATE_FACE_SHARE * len(f):
        problems.append(f"degenerate: {zero} of {len(f)} faces ({zero / len(f):.1%}) have zero area")
    tm = trimesh.Trimesh(v, f, process=True)  # merges vertices by position (uv seams split them)
    edges = np.sort(tm.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    open_edges = int(np.count_nonzero(counts == 1))
    odd = int(np.count_nonzero(counts > 2))
    if open_edges or odd:
        problems.append(f"not watertight: {open_edges} boundary edge(s) and {odd} edge(s) shared by more than two "
                        f"faces, of {len(counts)} (the back surface needs a closed mesh)")
    return problems
