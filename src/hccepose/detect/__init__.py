"""Where 2D boxes come from: detection files (BOP 2023 / COCO), the GT oracle, any detection source, and the
project's own detector (:mod:`.network`, :mod:`.targets`, :mod:`.predictor`, :mod:`.checkpoint`)."""

from hccepose.detect.boxes import BoxDetection, DetectionFile, DetectionSource, GTBoxes
from hccepose.detect.checkpoint import load_detector_checkpoint, save_detector_checkpoint
from hccepose.detect.files import load_any_detections, load_image_map, select_for_targets
from hccepose.detect.network import PRESETS, DetectorConfig, build_detector, load_pretrained_backbone, preset_config
from hccepose.detect.predictor import Detector, DetectorSource, keep_top_k_per_object

__all__ = ["PRESETS", "BoxDetection", "DetectionFile", "DetectionSource", "Detector", "DetectorConfig", "GTBoxes",
           "DetectorSource", "build_detector", "keep_top_k_per_object", "load_any_detections",
           "load_detector_checkpoint", "load_image_map", "load_pretrained_backbone", "preset_config",
           "save_detector_checkpoint", "select_for_targets"]
