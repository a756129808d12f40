"""Torch datasets for training: instances of one object, crops with DZI jitter, augmentation, code targets; the
balanced crops of several objects for a shared network (:mod:`.multi`)."""

from hccepose.data.crops import dzi_crop, warp_image, warp_mask
from hccepose.data.dataset import CropDataset, CropSettings, encode_labels, worker_init
from hccepose.data.instances import TrainInstance, collect_instances
from hccepose.data.multi import MultiObjectCropDataset
from hccepose.data.sampler import StepSampler

__all__ = ["CropDataset", "CropSettings", "MultiObjectCropDataset", "StepSampler", "TrainInstance",
           "collect_instances", "dzi_crop", "encode_labels", "warp_image", "warp_mask", "worker_init"]
