"""The detector's preset names, in a module without torch (so that the training settings and the command line
can offer them without loading the network): the keys of :data:`hccepose.detect.network.PRESETS`."""

from __future__ import annotations

#: ``cpu``: half resolution, learns within minutes; ``gpu``: full resolution (a test pins them to PRESETS' keys)
PRESET_NAMES = ("cpu", "gpu")

__all__ = ["PRESET_NAMES"]
