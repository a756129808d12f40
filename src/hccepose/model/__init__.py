"""Networks (:mod:`.network`), the hierarchical loss (:mod:`.loss`), the one output decoder (:mod:`.decode`) and
the checkpoint record (:mod:`.checkpoint`)."""

from __future__ import annotations

import importlib
from typing import Any

#: public name -> the submodule defining it, imported on first use (``import hccepose.X.sub`` does not
#: import the others: the submodules that need no torch stay torch-free)
_EXPORTS = {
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


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
