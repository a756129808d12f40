"""One renderer for everything that needs pixels from a mesh: a numba CPU z-buffer rasteriser that keeps the
nearest and the farthest hit per pixel (a visibility buffer), and what derives from it: front/back object
coordinates, depth, masks, shaded RGB and training labels. See :mod:`hccepose.render.raster` for the pixel
convention (pixel (i, j) sampled at image point (i, j)) and the near-plane rule (triangles skipped)."""

from hccepose.render.labels import (
    LabelMaps,
    label_pose,
    label_transform,
    render_labels,
)
from hccepose.render.maps import ObjectRender, SceneRender, render_object, render_scene
from hccepose.render.raster import NEAR_MM, VisibilityBuffer, rasterise
from hccepose.render.shading import Light, default_lights, random_lights, render_rgb, supersampled_camera

__all__ = [
    "NEAR_MM", "LabelMaps", "Light", "ObjectRender", "SceneRender", "VisibilityBuffer",
    "default_lights", "label_pose", "label_transform",
    "random_lights", "rasterise", "render_labels", "render_object", "render_rgb",
    "render_scene", "supersampled_camera",
]
