"""Training one network for one object.

:mod:`.loop` (``train``, the step loop), :mod:`.run` (the per-process state and its set-up / resume),
:mod:`.setup` (network config, object, crop datasets from a TrainConfig), :mod:`.validation` (crop metrics,
decode levels), :mod:`.schedule` (learning rate, progress), :mod:`.precision` (AMP, Adam),
:mod:`.distributed` (torchrun / DDP), :mod:`.logs` (metrics.jsonl, TensorBoard, progress bar). Checkpoints are
:mod:`hccepose.model.checkpoint`'s.
"""

from hccepose.train.distributed import DistContext, init_distributed, resolve_device
from hccepose.train.loop import TrainResult, save_run_checkpoint, train, train_step
from hccepose.train.precision import adam_optimizer, amp_enabled, autocast_context, cpu_has_fast_bf16
from hccepose.train.run import Run, resume_from, setup_run
from hccepose.train.schedule import lr_factor, progress, projected_total
from hccepose.train.setup import build_datasets, crop_settings, load_object, network_config
from hccepose.train.validation import THRESHOLDS_PERCENT, evaluate_crops, select_decode_levels

__all__ = [
    "THRESHOLDS_PERCENT",
    "DistContext",
    "Run",
    "TrainResult",
    "adam_optimizer",
    "amp_enabled",
    "autocast_context",
    "build_datasets",
    "cpu_has_fast_bf16",
    "crop_settings",
    "evaluate_crops",
    "init_distributed",
    "load_object",
    "lr_factor",
    "network_config",
    "progress",
    "projected_total",
    "resolve_device",
    "resume_from",
    "save_run_checkpoint",
    "select_decode_levels",
    "setup_run",
    "train",
    "train_step",
]
