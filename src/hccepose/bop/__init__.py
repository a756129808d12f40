"""The BOP dataset format: typed records, readers (``load_*``) and writers (``save_*``) as the BOP toolkit
defines them; images are read and written by :mod:`.images` (``read_*`` / ``write_*``)."""

from hccepose.bop.coco_gt import (
    CocoAnnotation,
    CocoImage,
    SceneGtCoco,
    load_scene_gt_coco,
    save_scene_gt_coco,
    write_scene_gt_coco,
)
from hccepose.bop.dataset import BopDataset, BopScene, BopSplit, InstanceRef, image_filename, mask_filename
from hccepose.bop.detections import Detection, load_detections, mask_to_rle, rle_to_mask, save_detections
from hccepose.bop.errors import BopFormatError
from hccepose.bop.images import read_depth, read_mask, read_rgb, write_depth, write_mask, write_rgb
from hccepose.bop.models_info import load_models_info, save_models_info
from hccepose.bop.results import (
    PoseResult,
    load_results_csv,
    parse_results_filename,
    read_results_csv,
    results_filename,
    save_results_csv,
    write_results_csv,
)
from hccepose.bop.scene_files import (
    CameraInfo,
    GTInfo,
    GTInstance,
    load_camera_json,
    load_scene_camera,
    load_scene_gt,
    load_scene_gt_info,
    save_camera_json,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
    write_camera_json,
    write_scene_camera,
    write_scene_gt,
    write_scene_gt_info,
)
from hccepose.bop.targets import (
    ImageTarget,
    TestTarget,
    load_image_targets,
    load_test_targets,
    save_image_targets,
    save_test_targets,
)
from hccepose.core.model_info import ContinuousSymmetry, ModelInfo

__all__ = [
    "BopDataset", "BopFormatError", "BopScene", "BopSplit", "CameraInfo", "CocoAnnotation", "CocoImage",
    "ContinuousSymmetry", "Detection", "GTInfo", "GTInstance", "ImageTarget", "InstanceRef", "ModelInfo",
    "PoseResult", "SceneGtCoco", "TestTarget", "image_filename", "load_camera_json", "load_detections",
    "load_image_targets", "load_models_info", "load_results_csv", "load_scene_camera", "load_scene_gt",
    "load_scene_gt_coco", "load_scene_gt_info", "load_test_targets", "mask_filename", "mask_to_rle",
    "parse_results_filename", "read_depth", "read_mask", "read_rgb", "results_filename", "rle_to_mask",
    "save_camera_json", "save_detections", "save_image_targets", "save_models_info", "save_results_csv",
    "save_scene_camera", "save_scene_gt", "save_scene_gt_coco", "save_scene_gt_info", "save_test_targets",
    "write_depth", "write_mask", "write_rgb",
    # deprecated names (warn, then call their save_* / load_* replacement), kept one release
    "read_results_csv", "write_camera_json", "write_results_csv", "write_scene_camera", "write_scene_gt",
    "write_scene_gt_coco", "write_scene_gt_info",
]
