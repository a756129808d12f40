"""The PnP's settings (:class:`PnPSettings`): how the Estimator's RANSAC-PnP turns one crop's dense
correspondences into a pose. The choices and the default confidence floor are the pnp modules' own."""

from __future__ import annotations

from dataclasses import dataclass

from hccepose.config import setting, validate
from hccepose.pnp.correspondences import STRATEGIES
from hccepose.pnp.refine import REFINE_ERRORS
from hccepose.pnp.solver import MIN_CONFIDENCE, SCORINGS


@dataclass(frozen=True)
class PnPSettings:
    """The arguments of :func:`hccepose.pnp.solve_pose` that are settings (the per-crop inlier threshold is
    ``max(threshold_px, threshold_output_px * crop side / output size)``, image pixels)."""

    strategy: str = setting("bfu", help="correspondences: front, back, both, or both + interior (the method)",
                            choices=STRATEGIES)
    iterations: int = setting(150, help="RANSAC hypotheses per object", min=1)
    threshold_px: float = setting(2.0, help="RANSAC inlier threshold in image pixels", above=0)
    threshold_output_px: float = setting(1.5, help="the threshold's floor in network output pixels", above=0)
    refine_error: str = setting("object", help="what the final refinement minimises", choices=REFINE_ERRORS)
    scoring: str = setting("marginal", help="how RANSAC ranks hypotheses: the MSAC score over 0.5-4x the threshold "
                                            "(marginal) or the inlier count at it (count, the first round)",
                           choices=SCORINGS)
    min_confidence: float = setting(MIN_CONFIDENCE, help="poses whose PnP confidence (share of pixels the pose "
                                                         "explains) is below this are failures", min=0, max=1)
    seed: int = setting(0, help="RANSAC seed")

    def __post_init__(self) -> None:
        validate(self)
