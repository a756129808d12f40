"""Networks (:mod:`.network`), the hierarchical loss (:mod:`.loss`), the one output decoder (:mod:`.decode`) and
the checkpoint record (:mod:`.checkpoint`) and its file names in a run folder (:mod:`.checkpoint_files`)."""

from __future__ import annotations

from hccepose.core.lazy import lazy_exports

#: public name -> the submodule defining it, imported on first use (``import hccepose.X.sub`` does not
#: import the others: the submodules that need no torch stay torch-free)
_EXPORTS = {
    "BEST_CHECKPOINT": "checkpoint_files",
    "CHECKPOINT_NAMES": "checkpoint_files",
    "LAST_CHECKPOINT": "checkpoint_files",
    "find_checkpoint": "checkpoint_files",
    "CHECKPOINT_FORMAT": "checkpoint",
    "CHECKPOINT_VERSION": "checkpoint",
    "Checkpoint": "checkpoint",
    "ResumeState": "checkpoint",
    "build_model": "checkpoint",
    "load_checkpoint": "checkpoint",
    "load_network": "checkpoint",
    "save_checkpoint": "checkpoint",
    "DecodedOutput": "decode",
    "decode_codes": "decode",
    "decode_output": "decode",
    "output_probabilities": "decode",
    "HierarchicalLoss": "loss",
    "histogram_weights": "loss",
    "IMAGENET_MEAN": "network",
    "IMAGENET_STD": "network",
    "PRESETS": "network",
    "NetworkConfig": "network",
    "build_network": "network",
    "load_pretrained": "network",
    "normalise_images": "network",
    "split_output": "network",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
