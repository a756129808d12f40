"""Where 2D boxes come from: detection files (BOP 2023 / COCO), the GT oracle, any detection source, and the
project's own detector (:mod:`.network`, :mod:`.targets`, :mod:`.predictor`, :mod:`.checkpoint`)."""

from __future__ import annotations

from hccepose.core.lazy import lazy_exports

#: public name -> the submodule defining it, imported on first use (``import hccepose.X.sub`` does not
#: import the others: the submodules that need no torch stay torch-free)
_EXPORTS = {
    "BoxDetection": "boxes",
    "DetectionFile": "boxes",
    "DetectionSource": "boxes",
    "GTBoxes": "boxes",
    "load_detector_checkpoint": "checkpoint",
    "save_detector_checkpoint": "checkpoint",
    "load_any_detections": "files",
    "load_image_map": "files",
    "select_for_targets": "files",
    "PRESETS": "network",
    "DetectorConfig": "network",
    "build_detector": "network",
    "load_pretrained_backbone": "network",
    "preset_config": "network",
    "Detector": "predictor",
    "DetectorSource": "predictor",
    "keep_top_k_per_object": "predictor",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
