"""The frames of a video (``synth --video``): a camera moving smoothly around one scene, and occluders passing
between it and a target.

The camera looks at the targets' centre from a distance where the scene's scale spans the middle of
``object_fraction`` of the image height; its azimuth turns by ``speed`` degrees per frame, changing by
``acceleration`` degrees per frame per frame (azimuth(k) = a0 + speed k + acceleration k^2 / 2), and its
elevation swings once over the video by a quarter of the elevation range about its middle. The lights, their
ambient and specular shares and the background are drawn once per video, so frames differ only by the motion.

``occlusions`` passes of an occluder (a box twice the target's apparent size at its
depth) cross the line of sight of one target, at 45 % of the way from the camera, evenly spread over the
video: each pass lasts :data:`PASS_FRAMES` frames, sliding sideways at a constant speed, and hides the whole
target for about its middle quarter.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hccepose.render.shading import random_lights
from hccepose.synth.scene import CameraPose, LayoutParams, Placed, SceneLayout, look_at
from hccepose.synth.shapes import distractor_mesh

#: frames one occluder pass takes
PASS_FRAMES = 16
#: where the occluder crosses the line of sight: this share of the way from the camera to the target
OCCLUDER_DEPTH = 0.45
#: the occluder's extent over the target's apparent extent at the occluder's depth
OCCLUDER_SCALE = 2.0


@dataclass
class VideoPath:
    """Per frame a camera and the occluders posed in the world; ``look``: render_rgb's keywords shared by all
    frames (lights, ambient, specular, background)."""

    cameras: list[CameraPose]
    occluders: list[list[Placed]]
    look: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.cameras)

    def frame(self, k: int) -> tuple[CameraPose, list[Placed]]:
        """Frame ``k``'s camera and occluders."""
        return self.cameras[k], self.occluders[k]


def video_path(ctx: Any, rng: np.random.Generator, layout: SceneLayout) -> VideoPath:
    """The path of one scene of a split (``ctx``: the generator's context: its cfg's ``images_per_scene``,
    ``video_speed``, ``video_acceleration``, ``video_occlusions``, the camera K, the layout settings and the
    textures)."""
    cfg = ctx.cfg
    return camera_path(rng, layout, float(ctx.K[1, 1]), cfg.width, cfg.height, cfg.images_per_scene, ctx.layout,
                       cfg.video_speed, cfg.video_acceleration, cfg.video_occlusions, ctx.textures)


def pass_windows(n_frames: int, occlusions: int) -> list[tuple[int, int]]:
    """The (first, last + 1) frames of each occluder pass, evenly spread (each PASS_FRAMES long, fewer when
    the video is short), centred at the k / (occlusions + 1) points of the video."""
    if occlusions == 0:
        return []
    length = min(PASS_FRAMES, max(2, n_frames // (occlusions + 1)))
    centres = np.linspace(0, n_frames, occlusions + 2)[1:-1]
    firsts = [max(int(round(c - length / 2)), 0) for c in centres]
    return [(f, min(f + length, n_frames)) for f in firsts]


def camera_path(rng: np.random.Generator, layout: SceneLayout, fy: float, width: int, height: int,
                n_frames: int, params: LayoutParams, speed: float, acceleration: float, occlusions: int,
                textures) -> VideoPath:
    """The video's cameras and occluders (see the module docstring); ``textures.sample(rng, h, w)`` gives the
    background and the occluders' textures."""
    frac = float(np.mean(params.object_fraction))
    distance = fy * layout.scale / (frac * height)
    centre = np.mean([p.t for p in layout.targets], axis=0) if layout.targets else np.zeros(3)
    e_lo, e_hi = params.elevation_deg
    elev0, swing = (e_lo + e_hi) / 2, (e_hi - e_lo) / 4
    azim0, phase = rng.uniform(0, 360), rng.uniform(0, 2 * np.pi)
    cameras = []
    for k in range(n_frames):
        azim = np.deg2rad(azim0 + speed * k + 0.5 * acceleration * k * k)
        elev = np.deg2rad(elev0 + swing * np.sin(phase + 2 * np.pi * k / max(n_frames, 1)))
        position = centre + distance * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim),
                                                 np.sin(elev)])
        R, t = look_at(position, centre)
        cameras.append(CameraPose(R, t, distance))
    occluders: list[list[Placed]] = [[] for _ in range(n_frames)]
    for first, stop in pass_windows(n_frames, occlusions):
        target = layout.targets[int(rng.integers(len(layout.targets)))]
        size = OCCLUDER_SCALE * OCCLUDER_DEPTH * float(target.radius) * 2
        mesh = distractor_mesh(rng, size, textures.sample(rng, 128, 128), shape="box")
        radius = float(np.linalg.norm(mesh.vertices, axis=1).max())
        reach = 0.5 * size + OCCLUDER_DEPTH * float(target.radius) * 2  # from one side clear to the other
        for k in range(first, stop):
            s = -reach + 2 * reach * (k - first + 0.5) / (stop - first)
            cam = cameras[k]
            position = -cam.R_w2c.T @ cam.t_w2c
            right = cam.R_w2c[0]
            place = position + OCCLUDER_DEPTH * (target.t - position) + s * right
            occluders[k].append(Placed(mesh, cam.R_w2c.T.copy(), place, radius))
    ambient, specular = float(rng.uniform(0.15, 0.45)), float(rng.uniform(0.0, 0.4))
    look = {"lights": random_lights(rng), "ambient": ambient, "specular": specular,
            "background": textures.sample(rng, height, width)}
    return VideoPath(cameras, occluders, look)
