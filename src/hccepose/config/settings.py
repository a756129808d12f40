"""The settings that have not yet moved beside the code that reads them: :class:`InferenceSettings` (the
training settings are :mod:`hccepose.train.config`'s)."""

from __future__ import annotations

from dataclasses import dataclass

from hccepose.config.schema import setting, validate

#: The choices below restate the names their owners define above this floor (PnP strategies and refinements);
#: tests pin them equal.
STRATEGIES = ("f", "b", "bf", "bfu")
REFINE_ERRORS = ("object", "image")
SCORINGS = ("marginal", "count")
#: pnp.MIN_CONFIDENCE restated (config sits below pnp; tests/test_pnp_settings.py pins them equal).
MIN_CONFIDENCE = 0.005


@dataclass
class InferenceSettings:
    """How the Estimator turns network outputs into poses."""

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
    mask_threshold: float = setting(0.5, help="mask probability from which a pixel's correspondences are used",
                                    above=0, max=0.999999)
    seed: int = setting(0, help="RANSAC seed")

    def __post_init__(self) -> None:
        validate(self)
