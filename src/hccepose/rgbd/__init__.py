"""The RGB-D path: a depth image turns each mask pixel's predicted object point into a 3D-3D correspondence.

``solve_pose_rgbd`` (:mod:`~hccepose.rgbd.solver`) runs the chain: the depth samples (``depth``), RANSAC with
Kabsch (``ransac``, ``kabsch``), the fusion with the RGB pose, and point-to-plane ICP against the depth points
(``icp``, ``surface``); its settings are :class:`~hccepose.rgbd.settings.RGBDSettings`."""

from hccepose.rgbd.depth import DepthSamples, backproject, check_depth, masked_points, sample_depth
from hccepose.rgbd.icp import IcpResult, icp_point_to_plane
from hccepose.rgbd.kabsch import kabsch, similarity_scale
from hccepose.rgbd.ransac import RigidFit, ransac_rigid
from hccepose.rgbd.settings import RGBDSettings
from hccepose.rgbd.solver import RGBDResult, fused_score, solve_pose_rgbd
from hccepose.rgbd.surface import ModelSurface

__all__ = ["DepthSamples", "IcpResult", "ModelSurface", "RGBDResult", "RGBDSettings", "RigidFit", "backproject",
           "check_depth", "fused_score", "icp_point_to_plane", "kabsch", "masked_points", "ransac_rigid",
           "sample_depth", "similarity_scale", "solve_pose_rgbd"]
