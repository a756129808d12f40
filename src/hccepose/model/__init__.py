"""Networks (:mod:`.network`), the hierarchical loss (:mod:`.loss`), the one output decoder (:mod:`.decode`) and
the checkpoint record (:mod:`.checkpoint`)."""

from hccepose.model.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    Checkpoint,
    ResumeState,
    build_model,
    load_checkpoint,
    load_network,
    save_checkpoint,
)
from hccepose.model.decode import DecodedOutput, decode_codes, decode_output, output_probabilities
from hccepose.model.loss import HierarchicalLoss, histogram_weights
from hccepose.model.network import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    PRESETS,
    NetworkConfig,
    build_network,
    load_pretrained,
    normalise_images,
    split_output,
)

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "PRESETS",
    "Checkpoint",
    "DecodedOutput",
    "HierarchicalLoss",
    "NetworkConfig",
    "ResumeState",
    "build_model",
    "build_network",
    "decode_codes",
    "decode_output",
    "histogram_weights",
    "load_checkpoint",
    "load_network",
    "load_pretrained",
    "normalise_images",
    "output_probabilities",
    "save_checkpoint",
    "split_output",
]
