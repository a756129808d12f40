"""Training one network for one object (and the detector).

:mod:`.config` (:class:`TrainConfig` in sections, the named recipes, :class:`DetectorTrainConfig`; no torch),
:mod:`.loop` (``train``, the step loop), :mod:`.run` (the per-process state and its set-up / resume),
:mod:`.setup` (network config, object, crop datasets from a TrainConfig), :mod:`.validation` (crop metrics,
decode levels), :mod:`.schedule` (learning rate, progress), :mod:`.precision` (AMP, Adam),
:mod:`.distributed` (torchrun / DDP), :mod:`.logs` (metrics.jsonl, TensorBoard, progress bar). Checkpoints are
:mod:`hccepose.model.checkpoint`'s. Names are imported from their submodule on first use, so that
``import hccepose.train.config`` does not import torch.
"""

from __future__ import annotations

from hccepose.core.lazy import lazy_exports

#: public name -> the submodule defining it, imported on first use
_EXPORTS = {
    "RECIPES": "config",
    "DataSettings": "config",
    "DetectorTrainConfig": "config",
    "LossSettings": "config",
    "NetworkSettings": "config",
    "OptimSettings": "config",
    "RunSettings": "config",
    "TrainConfig": "config",
    "ValidationSettings": "config",
    "compose": "config",
    "recipe": "config",
    "DistContext": "distributed",
    "init_distributed": "distributed",
    "resolve_device": "distributed",
    "TrainResult": "loop",
    "save_run_checkpoint": "loop",
    "train": "loop",
    "train_step": "loop",
    "adam_optimizer": "precision",
    "amp_enabled": "precision",
    "autocast_context": "precision",
    "cpu_has_fast_bf16": "precision",
    "Run": "run",
    "resume_from": "run",
    "setup_run": "run",
    "LR_SCHEDULES": "schedule",
    "lr_factor": "schedule",
    "progress": "schedule",
    "projected_total": "schedule",
    "build_datasets": "setup",
    "crop_settings": "setup",
    "load_object": "setup",
    "network_config": "setup",
    "THRESHOLDS_PERCENT": "validation",
    "evaluate_crops": "validation",
    "select_decode_levels": "validation",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
