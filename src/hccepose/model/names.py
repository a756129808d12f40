"""The names the model's settings choose from, in a module without torch (so that settings records and the
command line can offer them without loading the networks): the network presets (:data:`PRESET_NAMES`, the keys
of :data:`hccepose.model.network.PRESETS`), the loss's level weightings and code masks, and the shared
network's conditionings with their default."""

from __future__ import annotations

#: the network presets, in the order of :data:`hccepose.model.network.PRESETS` (a test pins them equal)
PRESET_NAMES = ("resnet34", "effnet-b4", "small", "lite")
#: :class:`hccepose.model.loss.HierarchicalLoss`'s per-level weightings (see its module docstring)
WEIGHTINGS = ("h0", "h1", "h3")
#: the pixels of the code loss: the predicted mask or the GT mask
CODE_MASKS = ("predicted", "gt")
#: how :class:`hccepose.model.shared.SharedCodeNetwork` tells its objects apart
CONDITIONINGS = ("heads", "film")
#: chosen on the validation split of benchmarks/shared_network.py's four-object dataset, where FiLM scored above
#: per-object heads after 150 and after 1,200 shared steps (benchmarks/RESULTS.md)
DEFAULT_CONDITIONING = "film"

__all__ = ["CODE_MASKS", "CONDITIONINGS", "DEFAULT_CONDITIONING", "PRESET_NAMES", "WEIGHTINGS"]
