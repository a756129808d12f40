"""Torch datasets for training: instances of one object, crops with DZI jitter, augmentation, code targets."""

from hccepose.data.crops import dzi_crop, warp_image, warp_mask
from hccepose.data.dataset import CropDataset, CropSettings, encode_labels, worker_init
from hccepose.data.instances import TrainInstance, collect_instances
from hccepose.data.sampler import StepSampler

__all__ = ["CropDataset", "CropSettings", "StepSampler", "TrainInstance", "collect_instances", "dzi_crop",
           "encode_labels", "warp_image", "warp_mask", "worker_init"]
