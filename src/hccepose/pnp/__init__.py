"""Ultra-dense 2D-3D correspondences and the constrained RANSAC-PnP (one 3D point per pixel per hypothesis).

``solve_pose`` (:mod:`~hccepose.pnp.solver`) runs the whole chain; its steps live in ``correspondences``,
``hypotheses``, ``minimal``, ``inliers``, ``refine`` and ``confidence``; its settings are
:class:`~hccepose.pnp.settings.PnPSettings`."""

from hccepose.pnp.correspondences import STRATEGIES, DenseCorrespondences, dense_correspondences, mean_nn_distance
from hccepose.pnp.hypotheses import Hypotheses, sample_hypotheses
from hccepose.pnp.refine import REFINE_ERRORS, pixel_rays, refine_pose
from hccepose.pnp.settings import PnPSettings
from hccepose.pnp.solver import MIN_CONFIDENCE, SCORINGS, PnPResult, solve_pose

__all__ = ["MIN_CONFIDENCE", "REFINE_ERRORS", "SCORINGS", "STRATEGIES", "DenseCorrespondences", "Hypotheses",
           "PnPResult", "PnPSettings", "dense_correspondences", "mean_nn_distance", "pixel_rays", "refine_pose",
           "sample_hypotheses", "solve_pose"]
