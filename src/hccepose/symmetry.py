"""Symmetries found from the mesh: the rotations that map the surface (and its colours, where the mesh has
them) onto itself within a tolerance, as BOP's models_info ``symmetries_discrete`` (4x4, mm) and
``symmetries_continuous`` (axis + offset) hold them.

How: every rotation symmetry fixes the surface's area centroid c and commutes with its second-moment matrix,
so its axis passes through c and is an eigenvector of that matrix (or lies in a degenerate eigenspace). The
candidates are therefore: 180-degree turns about the three eigenvectors (distinct eigenvalues); with two
equal eigenvalues, n-fold turns and continuous rotation about the distinct eigenvector, and 180-degree turns
about axes swept through the degenerate plane; with three equal ones (cube-like), n-fold turns about
directions spread over the sphere. A candidate is accepted when the largest distance from the turned surface
samples to the surface is at most ``tolerance x diameter`` (the residual, mm) and, for a coloured mesh, when
at most ``colour_fraction`` of the samples land on a colour that differs by more than ``colour_delta``. The
accepted turns are closed into a group, whose non-identity elements are checked and reported.

The moments are integrated exactly over the triangles and the samples are spread by area, so the result
does not depend on how the surface is triangulated.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize, minimize_scalar
from scipy.spatial import cKDTree

from hccepose.core.geometry import rotation_about_axis
from hccepose.core.model_info import ContinuousSymmetry
from hccepose.mesh import Mesh, diameter

log = logging.getLogger(__name__)

#: relative gap between two surface second moments below which they count as equal (candidate axes sweep the plane)
DEGENERATE_GAP = 0.05
#: angles (fractions of a turn, golden-ratio multiples) at which a continuous symmetry is tested
_CONTINUOUS_TURNS = tuple((k * 0.6180339887498949) % 1.0 for k in range(1, 6))
#: angle under which two group elements count as the same rotation (radians; distinct turns of a group of
#: order <= 24 about one axis differ by 15 degrees or more)
_SAME_ROTATION = 0.1
_MAX_GROUP = 120
#: the time estimate comes after this many measured candidates, when they took longer than ESTIMATE_SECONDS
ESTIMATE_AFTER = 3
ESTIMATE_SECONDS = 2.0


@dataclass
class Symmetries:
    """What :func:`detect_symmetries` found. ``discrete``: the non-identity elements of the discrete group
    (4x4, translation mm), ``continuous``: axis + offset (mm); the residuals (mm) are the largest
    sample-to-surface distances measured for each; ``colour_mismatch`` the share of samples whose colour
    changed (0 when the mesh is uncoloured)."""

    discrete: list[np.ndarray] = field(default_factory=list)
    discrete_residuals: list[float] = field(default_factory=list)
    continuous: list[ContinuousSymmetry] = field(default_factory=list)
    continuous_residuals: list[float] = field(default_factory=list)
    tolerance_mm: float = 0.0
    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    coloured: bool = False
    colour_ruled_out: int = 0  # rotations that fit the shape but not the colours (0 when colours are ignored)
    full_rotation: bool = False  # sphere-like: every rotation about the centre (continuous about z and x)

    def describe(self) -> str:
        """One line: e.g. ``continuous about [0, 0, 1] + 1 discrete (residual <= 0.02 mm)``."""
        parts = [f"continuous about {np.round(s.axis, 3).tolist()}" for s in self.continuous]
        if self.full_rotation:
            parts = [f"every rotation about {np.round(self.centre, 3).tolist()} (sphere-like, SO(3); written as "
                     f"continuous about the z and x axes through it)"]
        if self.discrete:
            parts.append(f"{len(self.discrete)} discrete")
        if not parts:
            if self.colour_ruled_out:
                return (f"none: the colours rule out {self.colour_ruled_out} rotation(s) that fit the shape "
                        f"(ignore the colours to keep the shape's symmetries)")
            return "none"
        worst = max(self.discrete_residuals + self.continuous_residuals)
        return " + ".join(parts) + f" (residual <= {worst:.3g} mm, tolerance {self.tolerance_mm:.3g} mm)"


class _Surface:
    """Area-weighted surface samples of a mesh, a k-d tree to measure distances to the surface, and colours."""

    def __init__(self, mesh: Mesh, n_query: int, n_reference: int, seed: int):
        self.mesh = mesh
        self.tri = mesh.vertices[mesh.faces]  # (F, 3, 3)
        cross = np.cross(self.tri[:, 1] - self.tri[:, 0], self.tri[:, 2] - self.tri[:, 0])
        self.area = 0.5 * np.linalg.norm(cross, axis=1)
        total = float(self.area.sum())
        if not total > 0:
            raise ValueError(f"mesh {mesh.name!r}: zero surface area, no symmetry can be measured")
        rng = np.random.default_rng(seed)
        self.query_faces, self.query_bary = self._sample(rng, n_query)
        self.query = self._points(self.query_faces, self.query_bary)
        ref_faces, ref_bary = self._sample(rng, n_reference)
        used = self.area > 0
        ref_faces = np.concatenate([ref_faces, np.nonzero(used)[0]])  # every face's centroid too
        ref_bary = np.concatenate([ref_bary, np.full((int(used.sum()), 3), 1.0 / 3.0)])
        self.ref_faces = ref_faces
        ref_points = self._points(ref_faces, ref_bary)
        self.tree = cKDTree(ref_points)
        self.spacing = float(np.sqrt(total / len(ref_faces)))
        coarse = min(n_reference, 10_000)  # area samples only: the screening tree
        self.coarse_tree = cKDTree(ref_points[:coarse])
        self.coarse_spacing = float(np.sqrt(total / coarse))
        self.coloured = mesh.vertex_colors is not None or mesh.texture is not None
        self.query_colours = self.colours(self.query_faces, self.query_bary) if self.coloured else None

    def _sample(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        faces = rng.choice(len(self.area), size=n, p=self.area / self.area.sum())
        u = rng.random((n, 2))
        flip = u.sum(axis=1) > 1.0
        u[flip] = 1.0 - u[flip]
        return faces, np.column_stack([1.0 - u.sum(axis=1), u])

    def _points(self, faces: np.ndarray, bary: np.ndarray) -> np.ndarray:
        return np.einsum("nk,nkd->nd", bary, self.tri[faces])

    def colours(self, faces: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """RGB in [0, 1] at barycentric points of faces (vertex colours interpolated, or the texture at the
        interpolated uv, nearest texel, v up)."""
        corners = self.mesh.faces[faces]
        if self.mesh.texture is not None:
            uv = np.einsum("nk,nkd->nd", bary, self.mesh.uv[corners])
            h, w = self.mesh.texture.shape[:2]
            col = np.clip(np.round((uv[:, 0] % 1.0) * (w - 1)), 0, w - 1).astype(np.int64)
            row = np.clip(np.round((1.0 - uv[:, 1] % 1.0) * (h - 1)), 0, h - 1).astype(np.int64)
            return self.mesh.texture[row, col].astype(np.float64) / 255.0
        return np.einsum("nk,nkd->nd", bary, self.mesh.vertex_colors[corners].astype(np.float64)) / 255.0

    def mean_distance(self, points: np.ndarray, cap: float, fine: bool = False) -> float:
        """Mean distance to the nearest reference sample (of the coarse set, or all with ``fine``), each capped
        at ``cap``: cheap and smooth, for screening and refining."""
        d, _ = (self.tree if fine else self.coarse_tree).query(points, distance_upper_bound=cap)
        return float(np.minimum(d, cap).mean())

    def exact(self, points: np.ndarray, k: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per point: distance to the surface (among the faces of its k nearest reference samples), that face
        and the barycentric coordinates of the closest point on it."""
        import trimesh

        _, idx = self.tree.query(points, k=k)
        faces = self.ref_faces[idx].reshape(len(points), k)
        tri = self.tri[faces.reshape(-1)]
        closest = trimesh.triangles.closest_point(tri, np.repeat(points, k, axis=0))
        d = np.linalg.norm(closest - np.repeat(points, k, axis=0), axis=1).reshape(-1, k)
        best = d.argmin(axis=1)
        rows = np.arange(len(points))
        face = faces[rows, best]
        point = closest.reshape(-1, k, 3)[rows, best]
        bary = trimesh.triangles.points_to_barycentric(self.tri[face], point)
        return d[rows, best], face, np.clip(bary, 0.0, 1.0)

    def distances(self, points: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`exact` with 8 candidates, then again with 64 for the points farther than a quarter of
        ``limit`` (near edges the nearest samples can all lie on the wrong face), farthest first, stopping once
        one is still beyond ``limit`` (the test has failed). Each distance is an upper bound of the true one.
        A point with no sample within ``limit`` + 3 sample spacings fails the test at once (its distance is inf)."""
        near, _ = self.tree.query(points, distance_upper_bound=limit + 3.0 * self.spacing)
        if not np.all(np.isfinite(near)):
            return near, np.zeros(len(points), dtype=np.int64), np.full((len(points), 3), 1.0 / 3.0)
        d, face, bary = self.exact(points)
        far = np.nonzero(d > 0.25 * limit)[0]
        far = far[np.argsort(-d[far])]
        for start in range(0, len(far), 256):
            rows = far[start:start + 256]
            d[rows], face[rows], bary[rows] = self.exact(points[rows], k=64)
            if d[rows].max() > limit:
                break
        return d, face, bary


@dataclass
class _Test:
    residual: float  # mm
    colour_mismatch: float
    ok: bool


class _Detector:
    def __init__(self, mesh: Mesh, tolerance: float, colour_delta: float, colour_fraction: float,
                 n_query: int, n_reference: int, seed: int, max_order: int,
                 on_progress: Callable[[str], None] | None = None):
        self.t0 = time.perf_counter()
        self.on_progress, self.bound = on_progress, 0
        self.s = _Surface(mesh, n_query, n_reference, seed)
        self.diameter = diameter(mesh.vertices)
        self.tol = tolerance * self.diameter
        self.colour_delta, self.colour_fraction, self.max_order = colour_delta, colour_fraction, max_order
        tri = self.s.tri
        area = self.s.area
        total = area.sum()
        self.centre = (area[:, None] * tri.mean(axis=1)).sum(axis=0) / total
        x = tri - self.centre
        s = x.sum(axis=1)
        second = (np.einsum("f,fki,fkj->ij", area, x, x) + np.einsum("f,fi,fj->ij", area, s, s)) / (12.0 * total)
        self.moments, self.axes = np.linalg.eigh(second)  # ascending; columns are the axes
        self.tested: list[tuple[np.ndarray, _Test]] = []
        self.colour_ruled_out = 0  # turns whose surface fits but whose colours do not
        self.screen = self.s.query[:: max(1, len(self.s.query) // 300)]
        self.refine_points = self.s.query[:: max(1, len(self.s.query) // 600)]

    def turn(self, points: np.ndarray, R: np.ndarray) -> np.ndarray:
        return (points - self.centre) @ R.T + self.centre

    def test(self, R: np.ndarray) -> _Test:
        """The residual and colour mismatch of the turn ``R`` about the centre (each rotation measured once)."""
        for done, result in self.tested:
            if _angle_between(done, R) < 1e-6:
                return result
        result = self._measure(R)
        self.tested.append((R, result))
        if len(self.tested) == ESTIMATE_AFTER and self.on_progress is not None:
            spent = time.perf_counter() - self.t0
            if spent > ESTIMATE_SECONDS:
                left = spent / ESTIMATE_AFTER * max(0, self.bound - ESTIMATE_AFTER)
                self.on_progress(f"{ESTIMATE_AFTER} candidate rotations measured in {spent:.1f} s; this shape's "
                                 f"search measures at most about {self.bound}: up to ~{left:.0f} s more")
        return result

    def expect(self, bound: int) -> None:
        """The search's bound on the number of candidates it measures (for the time estimate)."""
        self.bound = bound

    def _measure(self, R: np.ndarray) -> _Test:
        d, face, bary = self.s.distances(self.turn(self.s.query, R), self.tol)
        residual = float(d.max())
        mismatch = 0.0
        if self.s.coloured and np.isfinite(residual):
            diff = np.abs(self.s.colours(face, bary) - self.s.query_colours).max(axis=1)
            mismatch = float((diff > self.colour_delta).mean())
            if residual <= self.tol and mismatch > self.colour_fraction:
                self.colour_ruled_out += 1
        return _Test(residual, mismatch, residual <= self.tol and mismatch <= self.colour_fraction)

    def cheap(self, axis: np.ndarray, angle: float, fine: bool = False) -> float:
        """The mean capped distance of the turned screening samples (coarse), or of 600 query samples to all
        reference samples (``fine``, for refining an axis)."""
        pts = self.refine_points if fine else self.screen
        cap = 5.0 * self.tol + self.s.coarse_spacing
        return self.s.mean_distance(self.turn(pts, rotation_about_axis(axis, angle)), cap, fine)

    # ------------------------------------------------------------------------------ candidates per case

    def continuous(self, axis: np.ndarray) -> _Test | None:
        """The worst test over several angles if all pass, else None."""
        worst = None
        for turn in _CONTINUOUS_TURNS:
            t = self.test(rotation_about_axis(axis, 2.0 * np.pi * turn))
            if not t.ok:
                return None
            worst = t if worst is None or t.residual > worst.residual else worst
        return worst

    def best_order(self, axis: np.ndarray, orders: range) -> int:
        """The largest n whose 2 pi / n turn about ``axis`` passes (1 if none)."""
        for n in reversed(orders):
            if n >= 2 and self.test(rotation_about_axis(axis, 2.0 * np.pi / n)).ok:
                return n
        return 1

    def refine_in_plane(self, u: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
        """Axes in the plane (u, v) (through the centre) whose half turn looks best: the three lowest local
        minima of a 1-degree sweep, each refined."""
        phis = np.deg2rad(np.arange(0.0, 180.0, 1.0))
        axes = [np.cos(p) * u + np.sin(p) * v for p in phis]
        cost = np.array([self.cheap(a, np.pi) for a in axes])
        minima = [i for i in range(len(cost)) if cost[i] <= cost[i - 1] and cost[i] <= cost[(i + 1) % len(cost)]]
        found = []
        for i in sorted(minima, key=lambda i: cost[i])[:3]:
            step = phis[1] - phis[0]
            res = minimize_scalar(lambda p: self.cheap(np.cos(p) * u + np.sin(p) * v, np.pi, fine=True),
                                  bounds=(phis[i] - step, phis[i] + step), method="bounded",
                                  options={"xatol": 1e-4})
            found.append(np.cos(res.x) * u + np.sin(res.x) * v)
        return found

    def refine_axis(self, axis: np.ndarray, angle: float) -> np.ndarray:
        """An axis moved (two small angles) to lower the cheap residual of its turn by ``angle``."""
        e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)

        def moved(p: np.ndarray) -> np.ndarray:
            a = axis + p[0] * e1 + p[1] * e2
            return a / np.linalg.norm(a)

        res = minimize(lambda p: self.cheap(moved(p), angle, fine=True), np.zeros(2), method="Nelder-Mead",
                       options={"xatol": 1e-4, "fatol": 1e-6, "initial_simplex": [[0, 0], [0.02, 0], [0, 0.02]]})
        return moved(res.x)


def _rigid(R: np.ndarray, centre: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, centre - R @ centre
    T[np.abs(T) < 1e-12] = 0.0
    return T


def _angle_between(R1: np.ndarray, R2: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R1.T @ R2) - 1.0) / 2.0, -1.0, 1.0)))


def _close_group(generators: list[np.ndarray]) -> list[np.ndarray]:
    """Every product of the generators (rotations), identity first; at most _MAX_GROUP elements."""
    group = np.eye(3)[None]
    frontier = group
    while len(frontier) and len(group) < _MAX_GROUP:
        new = np.zeros((0, 3, 3))
        for h in generators:
            for p in h @ frontier:
                known = np.concatenate([group, new])
                cos = (np.einsum("nij,ij->n", known, p) - 1.0) / 2.0  # trace(K^T p) = sum K * p
                if np.all(np.arccos(np.clip(cos, -1.0, 1.0)) > _SAME_ROTATION):
                    new = np.concatenate([new, p[None]])
        group = np.concatenate([group, new])
        frontier = new
    return list(group[:_MAX_GROUP])


def _canonical_axis(a: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a)
    a[np.abs(a) < 1e-9] = 0.0
    return a if a[np.argmax(np.abs(a))] > 0 else -a


def _perpendicular(axis: np.ndarray) -> np.ndarray:
    """The model x (else y) axis made perpendicular to ``axis``."""
    for e in np.eye(3)[:2]:
        p = e - (e @ axis) * axis
        if np.linalg.norm(p) > 0.3:
            return p / np.linalg.norm(p)
    raise AssertionError("unreachable: x and y cannot both be parallel to one axis")


def _fibonacci_hemisphere(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    z = k / n  # z in (0, 1]: one direction per axis line
    phi = np.pi * (1.0 + 5.0**0.5) * k
    r = np.sqrt(1.0 - z**2)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def detect_symmetries(mesh: Mesh, tolerance: float = 0.01, *, colour: bool = True, colour_delta: float = 0.2,
                      colour_fraction: float = 0.02, samples: int = 4000, reference_samples: int = 40000,
                      max_order: int = 24, seed: int = 0,
                      on_progress: Callable[[str], None] | None = None) -> Symmetries:
    """The rotation symmetries of ``mesh`` (see the module docstring). ``tolerance``: the largest allowed
    surface distance as a fraction of the diameter; ``colour``: also require the colours to match where the
    mesh has vertex colours or a texture (``colour_delta``: a channel difference in [0, 1] that counts as a
    change; ``colour_fraction``: the share of samples allowed to change); ``samples``: surface samples whose
    distance is measured; ``max_order``: the highest n-fold turn tried (a finer turn that passes makes the
    symmetry continuous). Deterministic for a given ``seed``. ``on_progress``: called once with a time estimate
    (the measured time of the first candidates times the search's bound on their count) when the first
    :data:`ESTIMATE_AFTER` candidates took over :data:`ESTIMATE_SECONDS`."""
    if not (np.isfinite(tolerance) and 0 < tolerance < 1):
        raise ValueError(f"symmetry tolerance must be a fraction of the diameter in (0, 1), got {tolerance}")
    if samples < 100 or reference_samples < 1000:
        raise ValueError(f"samples must be >= 100 and reference_samples >= 1000, got {samples}, {reference_samples}")
    if max_order < 2:
        raise ValueError(f"max_order must be >= 2, got {max_order}")
    if not colour:
        mesh = Mesh(mesh.vertices, mesh.faces, name=mesh.name)
    det = _Detector(mesh, tolerance, colour_delta, colour_fraction, samples, reference_samples, seed, max_order,
                    on_progress)
    lam, E = det.moments, det.axes
    gap = DEGENERATE_GAP * max(float(lam[-1]), 1e-12)
    equal = [abs(lam[i] - lam[j]) < gap for i, j in ((0, 1), (1, 2), (0, 2))]
    out = Symmetries(tolerance_mm=det.tol, centre=det.centre, coloured=det.s.coloured)
    generators: list[np.ndarray] = []
    orders = range(2, max_order + 1)
    det.expect(_candidate_bound(sum(equal), max_order))
    if sum(equal) == 0:  # three distinct moments: only half turns about the eigenvectors
        generators = [rotation_about_axis(E[:, i], np.pi) for i in range(3)
                      if det.test(rotation_about_axis(E[:, i], np.pi)).ok]
    elif sum(equal) == 1:  # one degenerate plane: the distinct axis and half turns about in-plane axes
        k = [2, 0, 1][equal.index(True)]
        axis = E[:, k]
        u, v = (E[:, i] for i in range(3) if i != k)
        cont = det.continuous(axis)
        if cont is not None:
            generators = _continuous_case(det, axis, cont, out)
        else:
            n = det.best_order(axis, orders)
            if n > 1:
                generators.append(rotation_about_axis(axis, 2.0 * np.pi / n))
            for a in det.refine_in_plane(u, v):
                flip = rotation_about_axis(a, np.pi)
                if det.test(flip).ok:
                    generators.append(flip)
                    break
    else:  # three equal moments (cube-like): n-fold turns about directions spread over the sphere
        found = _isotropic_generators(det, (5, 4, 3, 2))
        if isinstance(found, tuple):  # a continuous axis among them
            generators = _continuous_case(det, *found, out)
        else:
            generators = found
    group = _close_group(generators)[1:]
    for R in group:
        t = det.test(R)
        if not t.ok:
            log.warning("mesh %r: a product of the found symmetries fails (residual %.3g mm, colour mismatch "
                        "%.3g); it is left out", mesh.name, t.residual, t.colour_mismatch)
            continue
        out.discrete.append(_rigid(R, det.centre))
        out.discrete_residuals.append(t.residual)
    out.colour_ruled_out = det.colour_ruled_out
    out.full_rotation = len(out.continuous) >= 2
    return out


def _candidate_bound(n_equal: int, max_order: int) -> int:
    """About how many candidate rotations a search measures at most, by the number of equal moment pairs: the
    three half turns; the continuous test, the n-fold turns, three in-plane half turns and the group's
    products; for the isotropic case the orders 5, 4, 3, 2 with a few axes each, and their group."""
    if n_equal == 0:
        return 3
    if n_equal == 1:
        return 2 * len(_CONTINUOUS_TURNS) + (max_order - 1) + 3 + 2 * max_order
    return 4 * 6 + len(_CONTINUOUS_TURNS) + 24


def _continuous_case(det: _Detector, axis: np.ndarray, cont: _Test, out: Symmetries) -> list[np.ndarray]:
    """Record the continuous symmetry about ``axis`` in ``out``; the generators left: a half turn about a
    perpendicular axis if it passes (then every perpendicular axis does). A mesh continuous about a
    perpendicular axis too is sphere-like (every rotation about the centre, SO(3)): it is written as continuous
    about the model z and x axes through the centre, which hccepose reads back as the full group
    (:func:`hccepose.core.geometry.full_rotation`) and BOP's tools as those two circles."""
    axis = _canonical_axis(axis)
    out.continuous.append(ContinuousSymmetry(axis=axis, offset=det.centre - (det.centre @ axis) * axis))
    out.continuous_residuals.append(cont.residual)
    other = _perpendicular(axis)
    second = det.continuous(other)
    if second is not None:
        log.warning("mesh %r is symmetric under every rotation (sphere-like, SO(3)); written as continuous about "
                    "the model z and x axes through its centre, evaluated with every rotation", det.s.mesh.name)
        out.continuous = [ContinuousSymmetry(axis=e, offset=det.centre - (det.centre @ e) * e) for e in np.eye(3)[::-2]]
        out.continuous_residuals.append(second.residual)
        return []
    flip = rotation_about_axis(other, np.pi)
    return [flip] if det.test(flip).ok else []


def _isotropic_generators(det: _Detector, orders: tuple[int, ...]) -> list[np.ndarray] | tuple[np.ndarray, _Test]:
    """Turns about directions over the sphere that pass, screened with the cheap residual, refined, tested;
    one per axis line and order, highest orders first, leaving out turns the found ones already generate.
    The first axis found is tested for continuous symmetry: if it has one, (axis, its test) is returned."""
    found: list[tuple[np.ndarray, int]] = []
    group = [np.eye(3)]
    limit = det.tol + det.s.coarse_spacing
    dirs = _fibonacci_hemisphere(300)
    for n in orders:
        angle = 2.0 * np.pi / n
        cost = np.array([det.cheap(a, angle) for a in dirs])
        for i in np.argsort(cost):
            if cost[i] > limit:
                break
            if any(m == n and abs(dirs[i] @ a) > np.cos(np.deg2rad(8.0)) for a, m in found):
                continue
            R = rotation_about_axis(dirs[i], angle)
            if any(_angle_between(R, g) < 0.3 for g in group):  # already a product of the found turns
                continue
            a = det.refine_axis(dirs[i], angle)
            if det.test(rotation_about_axis(a, angle)).ok:
                if not found:
                    cont = det.continuous(a)
                    if cont is not None:
                        return a, cont
                found.append((a, n))
                group = _close_group([rotation_about_axis(b, 2.0 * np.pi / m) for b, m in found])
    return [rotation_about_axis(a, 2.0 * np.pi / n) for a, n in found]


def symmetries_dict(result: Symmetries) -> dict:
    """The models_info.json keys of a detection: ``symmetries_discrete`` / ``symmetries_continuous`` where
    there are some, and the measured residuals (mm) beside them. A sphere-like mesh: continuous about the z and
    x axes through its centre (BOP's tools read these two circles; hccepose reads two non-parallel continuous
    axes as every rotation about their meeting point, :func:`hccepose.core.geometry.full_rotation`) and
    ``"symmetry_group": "SO(3)"`` beside them, for a reader (no tool needs it)."""
    entry: dict = {}
    if result.discrete:
        entry["symmetries_discrete"] = [[float(v) for v in T.ravel()] for T in result.discrete]
        entry["symmetries_discrete_residuals"] = [round(float(r), 6) for r in result.discrete_residuals]
    if result.continuous:
        entry["symmetries_continuous"] = [{"axis": [float(v) for v in s.axis], "offset": [float(v) for v in s.offset]}
                                          for s in result.continuous]
        entry["symmetries_continuous_residuals"] = [round(float(r), 6) for r in result.continuous_residuals]
    if result.full_rotation:
        entry["symmetry_group"] = "SO(3)"
    entry["symmetry_tolerance_mm"] = round(float(result.tolerance_mm), 6)
    return entry


__all__ = ["DEGENERATE_GAP", "ESTIMATE_AFTER", "ESTIMATE_SECONDS", "Symmetries", "detect_symmetries", "symmetries_dict"]
