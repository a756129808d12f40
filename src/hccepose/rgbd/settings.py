"""The RGB-D path's settings (:class:`RGBDSettings`), read by :func:`hccepose.rgbd.solve_pose_rgbd`. Their
names carry ``depth`` / ``icp`` so that they stay unique beside the PnP's in the Estimator's settings (one flat
mapping, one command-line flag each)."""

from __future__ import annotations

from dataclasses import dataclass

from hccepose.config import setting, validate


@dataclass(frozen=True)
class RGBDSettings:
    """Distances are in object diameters. ``depth_threshold`` and ``max_scale_error`` were chosen on the demo's
    validation split: the threshold where ADD(-S) stops rising, and a scale bound loose enough to keep poorly
    predicted instances on the depth path yet tight enough to catch a depth_scale 10x off
    (benchmarks/RESULTS.md, RGB-D)."""

    depth_threshold: float = setting(0.1, help="RGB-D: the 3D inlier distance, in object diameters", above=0)
    depth_iterations: int = setting(100, help="RGB-D: RANSAC's minimal sets (3D-3D)", min=1)
    min_depth_pixels: int = setting(30, help="RGB-D: mask pixels with depth needed (count)", min=0)
    min_depth_fraction: float = setting(0.2, help="RGB-D: mask pixels with depth needed (share of the mask)",
                                        min=0, max=1)
    max_scale_error: float = setting(3.0, help="RGB-D: the largest accepted ratio between measured and predicted "
                                               "sizes (either way)", min=1)
    icp_points: int = setting(600, help="RGB-D: depth points ICP uses at most", min=1)
    icp_rounds: int = setting(20, help="RGB-D: ICP rounds", min=1)
    icp_min_distance: float = setting(0.01, help="RGB-D: the floor of ICP's distance gate, in diameters", min=0)
    depth_min_confidence: float = setting(0.1, help="RGB-D: below this confidence (share of the mask's depth "
                                                    "points the pose explains) the pose is a failure", min=0, max=1)

    def __post_init__(self) -> None:
        validate(self)
