"""Random scene layouts and cameras: target objects and distractors on and above a ground plane and in the
air, cameras around the scene looking at it. The world frame has z up and the plane at z = 0 (mm).

Two placements (``LayoutParams.placement``):

- ``"mixed"``: uniformly random orientations, lying on the plane, hovering just above it or in the air
  (:data:`PLACEMENT_MODES`): every view of an object is equally likely.
- ``"resting"``: every object lies on the plane in one of its stable resting poses (a face of its convex hull
  that holds the centre of mass above it, drawn with its quasi-static probability, see :func:`resting_poses`),
  turned about the vertical by a uniform angle: what dropping objects on a table gives (BlenderProc's physics
  for BOP's PBR images, and the real test scenes of most BOP datasets).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hccepose.mesh import Mesh
from hccepose.synth.shapes import distractor_mesh, ground_plane

#: probabilities of an object lying on the plane, hovering just above it, or floating in the air ("mixed")
PLACEMENT_MODES = (("on", 0.5), ("above", 0.3), ("air", 0.2))
PLACEMENTS = ("mixed", "resting")


@dataclass
class Placed:
    """One object in the world: ``x_world = R @ x_model + t``; ``radius`` bounds the mesh about its origin."""

    mesh: Mesh
    R: np.ndarray
    t: np.ndarray
    radius: float
    obj_id: int | None = None  # None for distractors


@dataclass
class SceneLayout:
    """Objects of one scene: ``targets`` (annotated, in scene_gt order), ``distractors`` (no GT), the ground
    plane (half side ``plane_half`` mm, ``plane_texture``) and ``scale`` (largest target diameter, mm)."""

    targets: list[Placed]
    distractors: list[Placed]
    plane_half: float
    plane_texture: np.ndarray
    scale: float
    area_radius: float


@dataclass
class CameraPose:
    """World-to-camera pose (x_cam = R_w2c @ x_world + t_w2c) and the distance to its look-at point."""

    R_w2c: np.ndarray
    t_w2c: np.ndarray
    distance: float


@dataclass
class LayoutParams:
    """How scenes are drawn. Ranges are (low, high); angles in degrees."""

    targets_per_scene: tuple[int, int] = (2, 5)
    distractors: int = 3
    distractor_size: tuple[float, float] = (0.4, 1.2)  # times the mean target diameter
    area_radius: tuple[float, float] = (0.8, 1.4)  # times scale * sqrt(number of objects) / 2
    object_fraction: tuple[float, float] = (0.2, 0.55)  # target diameter / image height at the look-at point
    elevation_deg: tuple[float, float] = (12.0, 80.0)
    roll_deg: float = 30.0
    look_at_jitter: float = 0.15  # times scale
    overlap: float = 0.85  # bounding spheres may overlap down to this fraction of the sum of radii
    placement: str = "mixed"  # "mixed" | "resting" (see the module docstring)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniformly random rotation matrix (from a normalised Gaussian quaternion)."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


@dataclass(frozen=True)
class RestingPoses:
    """Stable resting orientations of a mesh on the plane z = 0: ``rotations`` [n, 3, 3] (model to world, the
    resting face down) and their quasi-static ``probabilities`` [n] (summing to 1)."""

    rotations: np.ndarray
    probabilities: np.ndarray

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """A random resting rotation, turned about the world z axis by a uniform angle."""
        k = int(rng.choice(len(self.probabilities), p=self.probabilities))
        return rotation_z(rng.uniform(0.0, 2.0 * np.pi)) @ self.rotations[k]


def rotation_z(angle: float) -> np.ndarray:
    """Rotation by ``angle`` radians about the z axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def resting_poses(mesh: Mesh) -> RestingPoses:
    """The stable resting poses of ``mesh`` (trimesh's quasi-static analysis of its convex hull faces).

    The centre of mass is that of the solid when the mesh is closed, else that of its convex hull (open
    primitives such as the uv-mapped distractors).
    """
    import trimesh

    tm = trimesh.Trimesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces), process=False)
    com = tm.center_mass if tm.is_watertight and tm.volume > 0 else tm.convex_hull.center_mass
    transforms, probs = trimesh.poses.compute_stable_poses(tm, center_mass=com)
    probs = np.asarray(probs, float)
    if len(probs) == 0 or not probs.sum() > 0:
        raise ValueError(f"mesh {mesh.name!r}: no stable resting pose found (is it degenerate?)")
    return RestingPoses(np.asarray(transforms, float)[:, :3, :3].copy(), probs / probs.sum())


_RESTING_CACHE: dict[int, tuple[Mesh, RestingPoses]] = {}


def cached_resting_poses(mesh: Mesh) -> RestingPoses:
    """:func:`resting_poses`, computed once per mesh object (the targets recur in every scene)."""
    hit = _RESTING_CACHE.get(id(mesh))
    if hit is None or hit[0] is not mesh:
        hit = (mesh, resting_poses(mesh))
        _RESTING_CACHE[id(mesh)] = hit
    return hit[1]


def look_at(position: np.ndarray, target: np.ndarray, roll: float = 0.0,
            up: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R, t) of an OpenCV camera (x right, y down, z forward) at ``position`` looking at
    ``target``, turned by ``roll`` radians about its optical axis."""
    fwd = np.asarray(target, float) - np.asarray(position, float)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, np.asarray(up, float))
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to the up vector")
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    c, s = np.cos(roll), np.sin(roll)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R
    return R, -R @ np.asarray(position, float)


def _mode(rng: np.random.Generator) -> str:
    names, probs = zip(*PLACEMENT_MODES)
    return names[int(rng.choice(len(names), p=np.array(probs) / sum(probs)))]


def place_objects(rng: np.random.Generator, meshes: list[Mesh], area_radius: float, scale: float,
                  overlap: float, occupied: list[tuple[np.ndarray, float]], tries: int = 30,
                  resting: list[RestingPoses] | None = None) -> list[Placed | None]:
    """Random poses for ``meshes`` in a disc of ``area_radius`` on and above the plane; a mesh that finds
    no place free of the ``occupied`` bounding spheres (updated in place) in ``tries`` gets None.
    ``resting`` (one per mesh): lay each mesh on the plane in one of its resting poses instead."""
    out: list[Placed | None] = []
    for i, mesh in enumerate(meshes):
        radius = float(np.linalg.norm(mesh.vertices, axis=1).max())
        placed = None
        for _ in range(tries):
            R = random_rotation(rng) if resting is None else resting[i].sample(rng)
            r, phi = area_radius * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
            if resting is None:
                mode = _mode(rng)
                lift = {"on": 0.0, "above": rng.uniform(0.02, 0.3), "air": rng.uniform(0.3, 1.5)}[mode] * scale
            else:
                lift = 0.0
            z = lift - (mesh.vertices @ R[2]).min()
            t = np.array([r * np.cos(phi), r * np.sin(phi), z])
            if all(np.linalg.norm(t - c) >= overlap * (radius + rc) for c, rc in occupied):
                placed = Placed(mesh, R, t, radius)
                occupied.append((t, radius))
                break
        out.append(placed)
    return out


def sample_layout(rng: np.random.Generator, meshes: dict[int, Mesh], diameters: dict[int, float],
                  obj_ids: list[int], params: LayoutParams, textures) -> SceneLayout:
    """One random scene: targets drawn from ``obj_ids`` (with repetition), distractors with random
    textures, and a textured ground plane. ``textures.sample(rng, h, w)`` gives texture images."""
    lo, hi = params.targets_per_scene
    ids = [int(obj_ids[int(k)]) for k in rng.integers(0, len(obj_ids), int(rng.integers(lo, hi + 1)))]
    scale = max(diameters[i] for i in ids)
    mean_diam = float(np.mean([diameters[i] for i in ids]))
    n_objects = len(ids) + params.distractors
    area = scale * np.sqrt(n_objects) / 2 * rng.uniform(*params.area_radius)
    occupied: list[tuple[np.ndarray, float]] = []
    rest = params.placement == "resting"
    placed = place_objects(rng, [meshes[i] for i in ids], area, scale, params.overlap, occupied,
                           resting=[cached_resting_poses(meshes[i]) for i in ids] if rest else None)
    targets = []
    for obj_id, p in zip(ids, placed):
        if p is not None:
            p.obj_id = obj_id
            targets.append(p)
    d_meshes = [distractor_mesh(rng, mean_diam * rng.uniform(*params.distractor_size), textures.sample(rng, 128, 128))
                for _ in range(params.distractors)]
    d_resting = [resting_poses(m) for m in d_meshes] if rest else None
    distractors = [p for p in place_objects(rng, d_meshes, area, scale, params.overlap, occupied, resting=d_resting)
                   if p is not None]
    return SceneLayout(targets, distractors, plane_half=area + scale, plane_texture=textures.sample(rng, 512, 512),
                       scale=scale, area_radius=area)


def sample_camera(rng: np.random.Generator, layout: SceneLayout, fy: float, height: int,
                  params: LayoutParams) -> CameraPose:
    """A camera above the plane looking at a random target (or the scene centre) from a random direction,
    at a distance where the scene's scale spans ``params.object_fraction`` of the image height."""
    frac = rng.uniform(*params.object_fraction)
    distance = fy * layout.scale / (frac * height)
    elev = np.deg2rad(rng.uniform(*params.elevation_deg))
    azim = rng.uniform(0, 2 * np.pi)
    if layout.targets and rng.random() < 0.8:
        centre = layout.targets[int(rng.integers(len(layout.targets)))].t
    else:
        centre = np.array([0.0, 0.0, 0.25 * layout.scale])
    target = centre + rng.normal(0.0, params.look_at_jitter * layout.scale, 3)
    position = target + distance * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    R, t = look_at(position, target, np.deg2rad(rng.uniform(-params.roll_deg, params.roll_deg)))
    return CameraPose(R, t, distance)


def camera_plane(layout: SceneLayout, cam: CameraPose, near: float) -> Mesh | None:
    """The ground plane cut to a square that lies wholly at camera depth >= ``near`` (the rasteriser skips
    triangles that reach behind the camera); None when the camera is below the plane or too close."""
    R, t = cam.R_w2c, cam.t_w2c
    if t[2] <= near:  # the world origin (scene centre on the plane) must be in front
        return None
    slope = abs(R[2, 0]) + abs(R[2, 1])  # z_cam of a corner (+-h, +-h, 0) is t_z +- h R20 +- h R21
    half = layout.plane_half if slope < 1e-12 else min(layout.plane_half, (t[2] - near) / slope)
    cam_pos = -R.T @ t
    if cam_pos[2] <= 0 or half < 0.25 * layout.area_radius:
        return None
    return ground_plane(half, layout.plane_half, layout.plane_texture)
