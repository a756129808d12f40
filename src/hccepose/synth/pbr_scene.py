"""Scenes for the Cycles renderer after the recipe of BOP's PBR training images (BlenderProc's BOP-challenge
scenes): target objects and distractors dropped by Blender's rigid-body physics into a box with walls; one random
procedural PBR material (noise, voronoi, brick, wave; or an image of the texture folder) on the floor and walls,
another on each distractor; one emissive ceiling plane and one point light of random colour and strength; the
targets keep their colours or texture with roughness and specular drawn; cameras on a shell around the objects
looking at a random point among them.

World frame: z up, the floor at z = 0, the box's walls at x, y = +-``half`` (mm). The poses after physics are the
truth: masks, visibility and depth come from our exact rasteriser for them (:func:`pbr_view`), Cycles renders only
the image (:func:`render_pbr`). Everything is drawn from the given numpy Generator, and Blender's physics is run
from a fresh scene, so a seed gives the same scene."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hccepose.mesh import Mesh
from hccepose.synth.annotate import ImageAnnotation, annotate_image, projected_window
from hccepose.synth.cycles import (
    PBR_TEXTURES,
    CyclesImage,
    CyclesSettings,
    PbrMaterial,
    PointLight,
    PosedObject,
    render_cycles,
    require_bpy,
)
from hccepose.synth.scene import CameraPose, LayoutParams, Placed, look_at, random_rotation
from hccepose.synth.shapes import distractor_mesh

_MM = 1e-3


@dataclass(frozen=True)
class PbrParams:
    """How PBR scenes are drawn (lengths in units of the scene's ``scale``, the largest target diameter; ranges
    (low, high)). BOP's values for ~0.1-0.2 m objects: a 4 x 4 m room, 200 W point light on a 1-1.5 m shell,
    ceiling strength 3-6, 3-10 s of physics, cameras at elevations of 5-89 degrees."""

    room_half: float = 10.0  # the walls' distance from the centre
    drop_height: tuple[float, float] = (0.6, 3.0)  # start heights above the floor
    physics_seconds: tuple[float, float] = (3.0, 10.0)  # until at rest, at least / at most
    rest_mm: float = 1.0  # at rest: no object moved more than this in the last second
    friction: float = 100.0
    damping: float = 0.99
    ceiling_strength: tuple[float, float] = (3.0, 6.0)
    light_colour: tuple[float, float] = (0.5, 1.0)  # each channel of both lights
    light_radius: tuple[float, float] = (6.5, 10.0)  # the point light's shell
    light_watts: tuple[float, float] = (100.0, 300.0)  # at 1.25 m; scaled with the square of the radius
    elevation_deg: tuple[float, float] = (5.0, 89.0)
    target_roughness: tuple[float, float] = (0.0, 1.0)
    target_specular: tuple[float, float] = (0.0, 1.0)
    fps: int = 24
    substeps: int = 20
    solver_iterations: int = 25
    margin_mm: float = 0.5  # Bullet's collision margin


@dataclass
class PbrScene:
    """One dropped scene: ``targets`` (annotated, scene_gt order) and ``distractors`` at rest (world frame, mm),
    their Cycles ``looks`` (same order: targets then distractors), the room (``half`` mm, walls ``wall_height``
    mm, ``room_material`` or ``room_texture``), the ceiling's emission and the point light (world frame)."""

    targets: list[Placed]
    distractors: list[Placed]
    looks: list[dict]
    half: float
    wall_height: float
    room_material: PbrMaterial | None
    room_texture: np.ndarray | None
    ceiling: tuple[float, float, float, float]
    light: PointLight
    scale: float


def _linear(rng: np.random.Generator) -> tuple[float, float, float]:
    return tuple(float(c) for c in rng.uniform(0.02, 1.0, 3) ** 2.2)


def random_material(rng: np.random.Generator) -> PbrMaterial:
    """A random procedural PBR material: texture, two colours, pattern scale (1-30 per metre), roughness,
    metallic (mostly low) and specular uniform in [0, 1]."""
    kind = PBR_TEXTURES[int(rng.integers(len(PBR_TEXTURES)))]
    return PbrMaterial(kind, _linear(rng), _linear(rng), float(np.exp(rng.uniform(np.log(1.0), np.log(30.0)))),
                       float(rng.uniform(0, 1)), float(rng.uniform(0, 1) ** 3), float(rng.uniform(0, 1)))


def _start_poses(rng: np.random.Generator, meshes: list[Mesh], area: float, scale: float,
                 params: PbrParams, tries: int = 50) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Uniform rotations and positions in the drop region (half side ``area``, heights ``drop_height``), free
    of each other's bounding spheres; None for a mesh that finds no free place."""
    occupied: list[tuple[np.ndarray, float]] = []
    out: list[tuple[np.ndarray, np.ndarray] | None] = []
    for mesh in meshes:
        radius = float(np.linalg.norm(mesh.vertices, axis=1).max())
        pose = None
        for _ in range(tries):
            R = random_rotation(rng)
            lo, hi = params.drop_height
            t = np.array([*rng.uniform(-area, area, 2), radius + rng.uniform(lo, hi) * scale])
            if all(np.linalg.norm(t - c) >= radius + rc for c, rc in occupied):
                pose = (R, t)
                occupied.append((t, radius))
                break
        out.append(pose)
    return out


def _box(bpy, name: str, centre, size, collection):
    """A box mesh about its object's origin placed at ``centre`` (mm): Bullet's box shape is centred there."""
    me = bpy.data.meshes.new(name)
    h = np.asarray(size, float) * _MM / 2
    corners = [h * np.array([x, y, z]) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    me.from_pydata([tuple(v) for v in corners], [], faces)
    me.update()
    ob = bpy.data.objects.new(name, me)
    ob.location = tuple(float(v) * _MM for v in centre)
    collection.objects.link(ob)
    return ob


def drop(meshes: list[Mesh], poses: list[tuple[np.ndarray, np.ndarray]], half: float, wall_height: float,
         params: PbrParams) -> list[tuple[np.ndarray, np.ndarray]]:
    """Blender's rigid-body physics (Bullet) for ``meshes`` (convex-hull shapes) starting at ``poses`` (world
    frame, mm) in a box (floor z = 0, walls at +-``half`` up to ``wall_height``, passive); run until at rest
    (``rest_mm`` in a second) within ``physics_seconds``. Returns the final poses (mm)."""
    bpy = require_bpy()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    bpy.ops.rigidbody.world_add()
    world = scene.rigidbody_world
    world.collection = bpy.data.collections.new("bodies")
    world.substeps_per_frame, world.solver_iterations = params.substeps, params.solver_iterations
    scene.render.fps = params.fps
    end = int(np.ceil(params.physics_seconds[1] * params.fps)) + 1
    world.point_cache.frame_start, world.point_cache.frame_end = 1, end
    scene.frame_start, scene.frame_end = 1, end
    thick = 0.2 * half
    room = [((0, 0, -thick / 2), (2 * half + 2 * thick, 2 * half + 2 * thick, thick))]
    for s in (-1, 1):
        room.append(((s * (half + thick / 2), 0, wall_height / 2), (thick, 2 * half + 2 * thick, wall_height)))
        room.append(((0, s * (half + thick / 2), wall_height / 2), (2 * half + 2 * thick, thick, wall_height)))
    bodies = [_box(bpy, f"room{k}", c, sz, scene.collection) for k, (c, sz) in enumerate(room)]
    objects = []
    for k, (mesh, (R, t)) in enumerate(zip(meshes, poses)):
        me = bpy.data.meshes.new(f"body{k}")
        me.from_pydata((mesh.vertices * _MM).tolist(), [], mesh.faces.tolist())
        me.update()
        ob = bpy.data.objects.new(f"body{k}", me)
        scene.collection.objects.link(ob)
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = R, np.asarray(t, float) * _MM
        ob.matrix_world = M.T.tolist()  # a 4x4 float property is assigned column by column
        objects.append(ob)
    for ob in bodies + objects:
        bpy.context.view_layer.objects.active = ob
        ob.select_set(True)
        bpy.ops.rigidbody.object_add()
        ob.select_set(False)
        rb = ob.rigid_body
        active = ob in objects
        rb.type = "ACTIVE" if active else "PASSIVE"
        rb.collision_shape = "CONVEX_HULL" if active else "BOX"
        rb.use_margin, rb.collision_margin = True, params.margin_mm * _MM
        rb.friction = params.friction
        if active:
            rb.mass, rb.linear_damping, rb.angular_damping = 1.0, params.damping, params.damping

    def positions() -> np.ndarray:
        return np.array([np.array(ob.matrix_world)[:3, 3] for ob in objects]) / _MM

    last = None
    for frame in range(1, end + 1):
        scene.frame_set(frame)
        if frame % params.fps == 0:
            now = positions()
            if (last is not None and frame >= params.physics_seconds[0] * params.fps
                    and np.abs(now - last).max() <= params.rest_mm):
                break
            last = now
    out = []
    for ob in objects:
        M = np.array(ob.matrix_world, float)
        U, _, Vt = np.linalg.svd(M[:3, :3])  # the float32 matrix, orthonormalised
        out.append((U @ Vt, M[:3, 3] / _MM))
    return out


def _inside(mesh: Mesh, R: np.ndarray, t: np.ndarray, half: float, height: float, tol: float) -> bool:
    X = mesh.vertices @ R.T + t
    return bool(X[:, 2].min() >= -tol and np.abs(X[:, :2]).max() <= half + tol and X[:, 2].max() <= height)


def sample_pbr_scene(rng: np.random.Generator, meshes: dict[int, Mesh], diameters: dict[int, float],
                     obj_ids: list[int], layout: LayoutParams, params: PbrParams, textures) -> PbrScene:
    """One dropped scene: ``layout.targets_per_scene`` targets drawn from ``obj_ids`` (with repetition) and
    ``layout.distractors`` random primitives fall into the box; ``textures.sample(rng, h, w)`` gives images (the
    room and the distractors take an image of the texture folder with the probability the source gives, else a
    procedural material)."""
    lo, hi = layout.targets_per_scene
    ids = [int(obj_ids[int(k)]) for k in rng.integers(0, len(obj_ids), int(rng.integers(lo, hi + 1)))]
    scale = max(diameters[i] for i in ids)
    mean_diam = float(np.mean([diameters[i] for i in ids]))
    d_meshes, d_looks = [], []
    for _ in range(layout.distractors):
        image = textures.sample(rng, 128, 128)
        d_meshes.append(distractor_mesh(rng, mean_diam * rng.uniform(*layout.distractor_size), image))
        use_image = bool(textures.files) and rng.random() < textures.image_prob
        d_looks.append({"material": None if use_image else random_material(rng)})
    t_looks = [{"roughness": float(rng.uniform(*params.target_roughness)),
                "specular": float(rng.uniform(*params.target_specular))} for _ in ids]
    all_meshes = [meshes[i] for i in ids] + d_meshes
    area = scale * np.sqrt(len(all_meshes)) / 2 * rng.uniform(*layout.area_radius)
    half, wall_height = params.room_half * scale, 2.0 * params.room_half * scale
    starts = _start_poses(rng, all_meshes, area, scale, params)
    kept = [k for k, p in enumerate(starts) if p is not None]
    finals = dict(zip(kept, drop([all_meshes[k] for k in kept], [starts[k] for k in kept], half, wall_height, params)))
    targets, distractors, looks_t, looks_d = [], [], [], []
    for k, (R, t) in finals.items():
        mesh = all_meshes[k]
        if not _inside(mesh, R, t, half, wall_height, 2 * params.margin_mm + 1.0):
            continue  # left the box (never expected with walls)
        radius = float(np.linalg.norm(mesh.vertices, axis=1).max())
        if k < len(ids):
            targets.append(Placed(mesh, R, t, radius, ids[k]))
            looks_t.append(t_looks[k])
        else:
            distractors.append(Placed(mesh, R, t, radius))
            looks_d.append(d_looks[k - len(ids)])
    room_image = bool(textures.files) and rng.random() < textures.image_prob
    room_texture = textures.sample(rng, 512, 512) if room_image else None
    room_material = None if room_image else random_material(rng)
    lc = params.light_colour
    ceiling = (*(float(c) for c in rng.uniform(*lc, 3)), float(rng.uniform(*params.ceiling_strength)))
    radius = rng.uniform(*params.light_radius) * scale
    elev, azim = np.deg2rad(rng.uniform(*params.elevation_deg)), rng.uniform(0, 2 * np.pi)
    position = radius * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    watts = rng.uniform(*params.light_watts) * (radius * _MM / 1.25) ** 2
    light = PointLight(position, float(watts), tuple(float(c) for c in rng.uniform(*lc, 3)))
    return PbrScene(targets, distractors, looks_t + looks_d, half, wall_height, room_material, room_texture,
                    ceiling, light, scale)


def _quad(corners: np.ndarray, texture: np.ndarray | None, name: str) -> Mesh:
    """A rectangle of 4 corners (world frame, mm, in order), uv over the whole texture when one is given."""
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    if texture is None:
        return Mesh(corners, faces, vertex_colors=np.full((4, 3), 128, np.uint8), name=name)
    return Mesh(corners, faces, uv=np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]), texture=texture,
                name=name)


def room_meshes(scene: PbrScene) -> tuple[list[Mesh], Mesh]:
    """The floor and four walls (world frame, mm) and the ceiling emitter (as BOP's: 1.5 x the floor's side, at
    2.5 x the walls' height, so that it subtends the same solid angle)."""
    h, z = scene.half, scene.wall_height
    c = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    planes = [_quad(np.c_[c, np.zeros(4)], scene.room_texture, "floor")]
    for a, b in ((0, 1), (1, 2), (2, 3), (3, 0)):
        planes.append(_quad(np.array([[*c[a], 0.0], [*c[b], 0.0], [*c[b], z], [*c[a], z]]), scene.room_texture,
                            "wall"))
    ceiling = _quad(np.c_[1.5 * c[::-1], np.full(4, 2.5 * z)], None, "ceiling")
    return planes, ceiling


def sample_pbr_camera(rng: np.random.Generator, scene: PbrScene, fy: float, height: int, layout: LayoutParams,
                      params: PbrParams) -> CameraPose | None:
    """A camera on a shell about a random point among the targets (the mean of a random subset of them), at an
    elevation in ``params.elevation_deg`` and the distance where the scene's scale spans
    ``layout.object_fraction`` of the image height, turned by up to ``layout.roll_deg`` about its axis; None when
    it would stand outside the box."""
    frac = rng.uniform(*layout.object_fraction)
    distance = fy * scene.scale / (frac * height)
    n = len(scene.targets)
    chosen = rng.choice(n, int(rng.integers(1, n + 1)), replace=False)
    point = np.mean([scene.targets[int(k)].t for k in chosen], axis=0)
    elev, azim = np.deg2rad(rng.uniform(*params.elevation_deg)), rng.uniform(0, 2 * np.pi)
    position = point + distance * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    roll = np.deg2rad(rng.uniform(-layout.roll_deg, layout.roll_deg))
    margin = 0.05 * scene.half
    if np.abs(position[:2]).max() > scene.half - margin or not margin < position[2] < scene.wall_height - margin:
        return None
    R, t = look_at(position, point, roll)
    return CameraPose(R, t, distance)


def clip_near(mesh: Mesh, R: np.ndarray, t: np.ndarray, near: float) -> Mesh | None:
    """The part of ``mesh`` at (R, t) (camera frame) with depth >= ``near``, as a mesh in the camera frame
    (geometry only: the rasteriser skips triangles that reach behind the camera); None when nothing is left."""
    X = mesh.vertices @ R.T + t
    verts: list[np.ndarray] = []
    for tri in mesh.faces:
        poly = [X[i] for i in tri]
        out = []
        for a, b in zip(poly, poly[1:] + poly[:1]):
            if a[2] >= near:
                out.append(a)
            if (a[2] >= near) != (b[2] >= near):
                s = (near - a[2]) / (b[2] - a[2])
                out.append(a + s * (b - a))
        for k in range(1, len(out) - 1):
            verts += [out[0], out[k], out[k + 1]]
    if not verts:
        return None
    return Mesh(np.array(verts), np.arange(len(verts)).reshape(-1, 3), name=mesh.name)


def _posed(p: Placed, cam: CameraPose) -> tuple[Mesh, np.ndarray, np.ndarray]:
    return p.mesh, cam.R_w2c @ p.R, cam.R_w2c @ p.t + cam.t_w2c


def pbr_view(scene: PbrScene, cam: CameraPose, K: np.ndarray, width: int, height: int, delta: float,
             min_visib: float, max_window: int):
    """The exact ground truth of one camera: (targets, occluders, annotation) with the targets and occluders as
    (mesh, R, t) in the camera frame (the room clipped to the near plane), or None when an object is nearer than
    ``near`` (max(10 mm, 5 % of the distance)), a target's window exceeds ``max_window`` pixels or no target is
    visible by ``min_visib``."""
    near = max(10.0, 0.05 * cam.distance)
    targets = [_posed(p, cam) for p in scene.targets]
    occluders = [_posed(p, cam) for p in scene.distractors]
    for mesh, R, t in targets + occluders:
        if (mesh.vertices @ R[2] + t[2]).min() < near:
            return None
    for mesh, R, t in targets:
        w = projected_window(mesh, K, R, t)
        if w.width * w.height > max_window:
            return None
    planes, ceiling = room_meshes(scene)
    for plane in planes + [ceiling]:
        clipped = clip_near(plane, cam.R_w2c, cam.t_w2c, near)
        if clipped is not None:
            occluders.append((clipped, np.eye(3), np.zeros(3)))
    ann: ImageAnnotation = annotate_image(targets, occluders, K, width, height, delta, max_window)
    if not any(g.px_count_visib > 0 and g.visib_fract >= min_visib for g in ann.infos):
        return None
    return targets, occluders, ann


def render_pbr(scene: PbrScene, cam: CameraPose, K: np.ndarray, width: int, height: int,
               settings: CyclesSettings) -> CyclesImage:
    """Cycles' image of ``scene`` from ``cam``; target k (scene_gt order) carries index k + 1 in the index pass,
    everything else 0."""
    objects = []
    for k, (p, look) in enumerate(zip(scene.targets + scene.distractors, scene.looks)):
        mesh, R, t = _posed(p, cam)
        target = k < len(scene.targets)
        objects.append(PosedObject(mesh, R, t, k + 1 if target else 0, roughness=look.get("roughness", 0.5),
                                   specular=look.get("specular", 0.5), material=look.get("material")))
    planes, ceiling = room_meshes(scene)
    for plane in planes:
        objects.append(PosedObject(plane, cam.R_w2c, cam.t_w2c, 0, roughness=0.7, material=scene.room_material))
    objects.append(PosedObject(ceiling, cam.R_w2c, cam.t_w2c, 0, emission=scene.ceiling))
    light = PointLight(cam.R_w2c @ scene.light.position + cam.t_w2c, scene.light.watts, scene.light.colour)
    return render_cycles(objects, K, width, height, [light], settings, world=(0.0, 0.0, 0.0))
