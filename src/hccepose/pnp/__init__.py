"""Ultra-dense 2D-3D correspondences and the constrained RANSAC-PnP (one 3D point per pixel per hypothesis)."""

from hccepose.pnp.solver import (
    REFINE_ERRORS,
    STRATEGIES,
    DenseCorrespondences,
    PnPResult,
    dense_correspondences,
    mean_nn_distance,
    pixel_rays,
    refine_pose,
    sample_hypotheses,
    solve_pose,
)

__all__ = ["REFINE_ERRORS", "STRATEGIES", "DenseCorrespondences", "PnPResult", "dense_correspondences",
           "mean_nn_distance", "pixel_rays", "refine_pose", "sample_hypotheses", "solve_pose"]
