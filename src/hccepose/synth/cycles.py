"""Blender's Cycles path tracer (the ``bpy`` package, the optional extra ``pbr``) for posed meshes seen by one
OpenCV camera: the RGB image and Cycles' own object-index and depth passes.

The scene is built in the camera frame (x right, y down, z forward, mm), scaled to metres for Blender; the
Blender camera sits at the origin turned by 180 degrees about x (it looks along -z with y up), with the focal
length, pixel aspect and lens shift that put pixel (i, j)'s centre on image point (u, v) = (i, j) of ``K``
(:func:`blender_camera`). Geometry truth (masks, visibility, depth) stays with our exact rasteriser; Cycles'
passes exist to check that both agree (tests/test_cycles.py)."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hccepose.core.errors import RunError
from hccepose.mesh import Mesh
from hccepose.synth.exr import read_exr

#: the devices Cycles can render on (``--device``)
CYCLES_DEVICES = ("cpu", "cuda", "optix")
#: the procedural textures of :class:`PbrMaterial` (Blender's noise, voronoi, brick and wave texture nodes)
PBR_TEXTURES = ("noise", "voronoi", "brick", "wave")
#: Blender units are metres
_MM = 1e-3
_SENSOR_MM = 36.0


def require_bpy():
    """The ``bpy`` module, or a RunError naming the extra that installs it."""
    try:
        import bpy
    except ImportError as exc:
        raise RunError("the Cycles renderer needs Blender as a Python module (bpy, Python 3.11): install the extra "
                       "with pip install -e \".[pbr]\" (or pip install bpy)") from exc
    return bpy


@dataclass(frozen=True)
class BlenderCamera:
    """Blender camera settings equal to an OpenCV ``K`` (horizontal sensor fit, ``sensor_width`` mm)."""

    lens: float
    sensor_width: float
    shift_x: float
    shift_y: float
    pixel_aspect_x: float
    pixel_aspect_y: float


def blender_camera(K: np.ndarray, width: int, height: int) -> BlenderCamera:
    """The Blender camera of intrinsics ``K`` (3x3) for a ``width`` x ``height`` image. Blender's pixel i spans
    [i, i + 1) of its sensor, so OpenCV's point (u, v) is Blender's (u + 1/2, v + 1/2): the principal point's
    offset from the image centre is measured from ((W - 1) / 2, (H - 1) / 2). ``fx != fy`` becomes a pixel
    aspect."""
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    ax, ay = (1.0, fx / fy) if fx >= fy else (fy / fx, 1.0)
    ratio = ay / ax
    return BlenderCamera(lens=fx * _SENSOR_MM / width, sensor_width=_SENSOR_MM,
                         shift_x=-(cx - (width - 1) / 2.0) / width,
                         shift_y=(cy - (height - 1) / 2.0) / width * ratio,
                         pixel_aspect_x=ax, pixel_aspect_y=ay)


@dataclass
class PointLight:
    """A point light at ``position`` (camera frame, mm) of ``watts`` and linear RGB ``colour``."""

    position: np.ndarray
    watts: float
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass
class CyclesSettings:
    """How Cycles renders: ``samples`` per pixel, OpenImageDenoise when ``denoise`` (and the build has it), the
    ``device`` (cpu | cuda | optix), CPU ``threads`` (0: all), the sampling ``seed``, light bounces."""

    samples: int = 2
    denoise: bool = True
    device: str = "cpu"
    threads: int = 0
    seed: int = 0
    max_bounces: int = 3


@dataclass
class CyclesImage:
    """One render: ``rgb`` (H, W, 3) uint8 (sRGB, Standard view transform), ``index`` (H, W) int32 (the object
    index pass: the ``pass_index`` of the surface hit, 0 for none), ``depth`` (H, W) float64 mm along the optical
    axis (0 where no surface)."""

    rgb: np.ndarray
    index: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True)
class PbrMaterial:
    """A procedural Principled BSDF: the ``texture`` (one of PBR_TEXTURES) at ``scale`` (pattern repeats per
    metre, in object coordinates) mixes linear RGB ``colour_a`` and ``colour_b``; ``roughness``, ``metallic`` and
    ``specular`` in [0, 1]."""

    texture: str
    colour_a: tuple[float, float, float]
    colour_b: tuple[float, float, float]
    scale: float
    roughness: float
    metallic: float
    specular: float


@dataclass
class PosedObject:
    """A mesh at (R, t) in the camera frame (mm); ``pass_index`` > 0 tags it in the index pass; ``roughness``,
    ``specular`` and ``metallic`` in [0, 1] for its Principled BSDF (with the mesh's colours or texture), or a
    procedural ``material`` instead; ``emission`` (r, g, b, strength): a light-emitting surface instead."""

    mesh: Mesh
    R: np.ndarray
    t: np.ndarray
    pass_index: int = 0
    roughness: float = 0.5
    specular: float = 0.5
    metallic: float = 0.0
    material: PbrMaterial | None = None
    emission: tuple[float, float, float, float] | None = None
    extra: dict = field(default_factory=dict)


def _srgb(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] to sRGB-encoded uint8 (Blender's Standard view transform)."""
    x = np.clip(linear, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.rint(s * 255.0).astype(np.uint8)


def _procedural(nodes, links, bsdf, m: PbrMaterial) -> None:
    """The texture of ``m`` on object coordinates into the base colour of ``bsdf``."""
    if m.texture not in PBR_TEXTURES:
        raise ValueError(f"material texture {m.texture!r} is not one of {PBR_TEXTURES}")
    coords = nodes.new("ShaderNodeTexCoord")
    tex = nodes.new({"noise": "ShaderNodeTexNoise", "voronoi": "ShaderNodeTexVoronoi", "brick": "ShaderNodeTexBrick",
                     "wave": "ShaderNodeTexWave"}[m.texture])
    links.new(coords.outputs["Object"], tex.inputs["Vector"])
    tex.inputs["Scale"].default_value = float(m.scale)
    if m.texture == "brick":
        tex.inputs["Color1"].default_value = (*m.colour_a, 1.0)
        tex.inputs["Color2"].default_value = (*m.colour_b, 1.0)
        tex.inputs["Mortar"].default_value = (*(0.5 * np.asarray(m.colour_a)), 1.0)
        links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
        return
    mix = nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    links.new(tex.outputs["Distance" if m.texture == "voronoi" else "Fac"], mix.inputs["Factor"])
    mix.inputs[6].default_value = (*m.colour_a, 1.0)  # A and B of the RGBA mix
    mix.inputs[7].default_value = (*m.colour_b, 1.0)
    links.new(mix.outputs[2], bsdf.inputs["Base Color"])


def _material(bpy, name: str, obj: PosedObject, image=None):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = nodes.get("Principled BSDF")
    if obj.emission is not None:
        bsdf.inputs["Base Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        bsdf.inputs["Emission Color"].default_value = (*obj.emission[:3], 1.0)
        bsdf.inputs["Emission Strength"].default_value = float(obj.emission[3])
        return mat
    if obj.material is not None:
        m = obj.material
        bsdf.inputs["Roughness"].default_value = float(m.roughness)
        bsdf.inputs["Metallic"].default_value = float(m.metallic)
        bsdf.inputs["Specular IOR Level"].default_value = float(m.specular)
        _procedural(nodes, links, bsdf, m)
        return mat
    bsdf.inputs["Roughness"].default_value = float(obj.roughness)
    bsdf.inputs["Metallic"].default_value = float(obj.metallic)
    bsdf.inputs["Specular IOR Level"].default_value = float(obj.specular)
    if image is not None:
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = image
        links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    elif obj.mesh.vertex_colors is not None:
        attr = nodes.new("ShaderNodeAttribute")
        attr.attribute_name = "Col"
        links.new(attr.outputs["Color"], bsdf.inputs["Base Color"])
    else:
        bsdf.inputs["Base Color"].default_value = (0.6, 0.6, 0.6, 1.0)
    return mat


def _image(bpy, name: str, texture: np.ndarray):
    """A Blender image of an RGB uint8 texture (rows top to bottom; Blender's go bottom to top)."""
    h, w = texture.shape[:2]
    img = bpy.data.images.new(name, w, h, alpha=False)
    rgba = np.concatenate([texture[::-1].astype(np.float32) / 255.0, np.ones((h, w, 1), np.float32)], axis=2)
    img.pixels.foreach_set(rgba.ravel())
    img.colorspace_settings.name = "sRGB"
    img.pack()
    return img


def _add_object(bpy, scene, k: int, obj: PosedObject) -> None:
    m = obj.mesh
    me = bpy.data.meshes.new(f"mesh{k}")
    me.from_pydata((m.vertices * _MM).tolist(), [], m.faces.tolist())  # the model frame: procedural textures stay
    image = None
    if m.uv is not None and obj.material is None and obj.emission is None:
        layer = me.uv_layers.new(name="UV")
        layer.data.foreach_set("uv", m.uv[m.faces.ravel()].astype(np.float32).ravel())
        image = _image(bpy, f"tex{k}", m.texture)
    elif m.vertex_colors is not None:
        col = me.color_attributes.new("Col", "FLOAT_COLOR", "POINT")
        lin = (m.vertex_colors.astype(np.float32) / 255.0) ** 2.2  # sRGB-encoded colours to linear
        col.data.foreach_set("color", np.concatenate([lin, np.ones((len(lin), 1), np.float32)], 1).ravel())
    me.update()
    ob = bpy.data.objects.new(f"obj{k}", me)
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = np.asarray(obj.R, float), np.asarray(obj.t, float) * _MM
    ob.matrix_world = pose.T.tolist()  # mathutils.Matrix from a list of rows, read column-major: transpose
    ob.pass_index = int(obj.pass_index)
    me.materials.append(_material(bpy, f"mat{k}", obj, image))
    scene.collection.objects.link(ob)


def _configure(bpy, scene, K: np.ndarray, width: int, height: int, settings: CyclesSettings) -> None:
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device = "CPU" if settings.device == "cpu" else "GPU"
    if settings.device != "cpu":
        prefs = bpy.context.preferences.addons["cycles"].preferences
        prefs.compute_device_type = settings.device.upper()
        prefs.get_devices()
        for d in prefs.devices:
            d.use = d.type != "CPU"
    c.samples = int(settings.samples)
    c.seed = int(settings.seed)
    c.use_adaptive_sampling = False
    c.max_bounces = c.diffuse_bounces = c.glossy_bounces = settings.max_bounces
    c.transmission_bounces = c.transparent_max_bounces = settings.max_bounces
    c.volume_bounces = 0
    import _cycles

    c.use_denoising = bool(settings.denoise and _cycles.with_openimagedenoise)
    if c.use_denoising:
        c.denoiser = "OPENIMAGEDENOISE"
        c.denoising_prefilter = "FAST"
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = int(width), int(height), 100
    r.threads_mode = "AUTO" if settings.threads == 0 else "FIXED"
    if settings.threads:
        r.threads = int(settings.threads)
    scene.view_settings.view_transform = "Standard"
    bc = blender_camera(K, width, height)
    r.pixel_aspect_x, r.pixel_aspect_y = bc.pixel_aspect_x, bc.pixel_aspect_y
    cam = bpy.data.cameras.new("camera")
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width, cam.lens = bc.sensor_width, bc.lens
    cam.shift_x, cam.shift_y = bc.shift_x, bc.shift_y
    cam.clip_start, cam.clip_end = 1e-3, 1e4
    ob = bpy.data.objects.new("camera", cam)
    ob.rotation_euler = (np.pi, 0.0, 0.0)  # OpenCV's camera frame: Blender's turned 180 degrees about x
    scene.collection.objects.link(ob)
    scene.camera = ob
    layer = scene.view_layers[0]
    layer.use_pass_z = True
    layer.use_pass_object_index = True
    im = r.image_settings
    im.file_format = "OPEN_EXR"
    im.media_type = "MULTI_LAYER_IMAGE"
    im.exr_codec = "NONE"
    im.color_depth = "32"
    im.use_exr_interleave = True  # one part: Blender refuses multi-part files with a pixel aspect


def render_cycles(objects: list[PosedObject], K: np.ndarray, width: int, height: int, lights: list[PointLight],
                  settings: CyclesSettings | None = None, world: tuple[float, float, float] = (0.05, 0.05, 0.05),
                  ) -> CyclesImage:
    """Render posed ``objects`` (camera frame, mm) lit by point ``lights`` and a uniform ``world`` colour
    (linear RGB) with Cycles; a fresh Blender scene each call (deterministic for ``settings.seed``)."""
    bpy = require_bpy()
    settings = settings or CyclesSettings()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    _configure(bpy, scene, np.asarray(K, float), width, height, settings)
    w = bpy.data.worlds.new("world")
    w.use_nodes = True
    w.node_tree.nodes["Background"].inputs["Color"].default_value = (*world, 1.0)
    scene.world = w
    for k, obj in enumerate(objects):
        _add_object(bpy, scene, k, obj)
    for k, light in enumerate(lights):
        data = bpy.data.lights.new(f"light{k}", "POINT")
        data.energy = float(light.watts)
        data.color = tuple(float(c) for c in light.colour)
        ob = bpy.data.objects.new(f"light{k}", data)
        ob.location = tuple(float(v) * _MM for v in light.position)
        scene.collection.objects.link(ob)
    with tempfile.TemporaryDirectory(prefix="hccepose-cycles-") as tmp:
        scene.render.filepath = str(Path(tmp) / "render.exr")
        bpy.ops.render.render(write_still=True)
        passes = read_exr(Path(tmp) / "render.exr")
    name = scene.view_layers[0].name
    rgb = np.stack([passes[f"{name}.Combined.{c}"] for c in "RGB"], axis=-1)
    z = passes[f"{name}.Depth.Z"].astype(np.float64) / _MM
    depth = np.where(z < 1e9, z, 0.0)
    index = np.rint(passes[f"{name}.Object Index.X"]).astype(np.int32)
    if not np.isfinite(rgb).all():
        raise RunError("Cycles returned non-finite pixels")
    return CyclesImage(_srgb(rgb), index, depth)
