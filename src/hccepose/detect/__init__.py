"""Where 2D boxes come from: detection files (BOP 2023 / COCO), the GT oracle, any detection source."""

from hccepose.detect.boxes import BoxDetection, DetectionFile, DetectionSource, GTBoxes

__all__ = ["BoxDetection", "DetectionFile", "DetectionSource", "GTBoxes"]
