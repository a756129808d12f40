"""The one output decoder: network logits -> mask probability, code probabilities and bits, front/back xyz (mm).

A network's output ``[B, 1 + 2C, h, w]`` (:func:`hccepose.model.network.split_output`) is turned into
coordinates in two steps, written once here and used by inference (:class:`hccepose.inference.Estimator`)
and by training's validation (``hccepose.train.validation``):

1. :func:`output_probabilities`: sigmoid of the mask and code logits, to the CPU as numpy float32;
2. :func:`decode_codes`: ``codec.decode`` (optionally from the first ``decode_levels`` levels only) and
   ``codec.denormalise`` with the object's models_info box, in a chosen float dtype.

:func:`decode_output` does both. Its inverse partner is the label encoder of the data pipeline
(:func:`hccepose.data.dataset.encode_labels`): coordinates -> codes, whose ideal logits decode back to the same
coordinates within the codec's quantisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hccepose.core import codec
from hccepose.core.model_info import ModelInfo

if TYPE_CHECKING:
    import torch

# torch is imported by the functions that take logits: decode_codes (numpy) serves the onnxruntime path without it


@dataclass(eq=False)
class DecodedOutput:
    """A batch of decoded network outputs (numpy, CPU). ``codes`` [B, 2, h, w, C] are the sigmoid code
    probabilities of (front, back); ``front_xyz`` / ``back_xyz`` [B, h, w, 3] object coordinates in mm
    (in the decode dtype); ``mask`` = ``mask_prob >= mask_threshold``; ``bits`` [B, 2, h, w, 3 L] the decoded
    binary digits (``codec.code_bits``) when asked for, else None."""

    mask_prob: np.ndarray
    mask: np.ndarray
    codes: np.ndarray
    front_xyz: np.ndarray
    back_xyz: np.ndarray
    bits: np.ndarray | None = None

    def channel_first_codes(self, b: int) -> np.ndarray:
        """Sample b's code probabilities as the network lays them out: [2C, h, w] (front channels, then back)."""
        codes = np.moveaxis(self.codes[b], -1, 1)  # [2, C, h, w]
        return codes.reshape(-1, *codes.shape[2:])


def output_probabilities(output: torch.Tensor, channels_per_surface: int) -> tuple[np.ndarray, np.ndarray]:
    """Logits [B, 1 + 2C, h, w] (any device, any float dtype) -> (mask probability [B, h, w], code
    probabilities [B, 2, h, w, C] for (front, back)), float32 numpy on the CPU."""
    import torch

    from hccepose.model.network import split_output

    with torch.no_grad():
        mask_logit, front, back = split_output(output.float(), channels_per_surface)
        mask_prob = torch.sigmoid(mask_logit[:, 0]).cpu().numpy()
        codes = torch.sigmoid(torch.stack([front, back], 1)).permute(0, 1, 3, 4, 2).cpu().numpy()
    return mask_prob, codes


def decode_codes(codes: np.ndarray, scheme: str, levels: int, info: ModelInfo, decode_levels: int | None = None,
                 dtype: type = np.float64) -> np.ndarray:
    """Code probabilities [..., C] -> object coordinates [..., 3] in mm, computed in ``dtype``.

    ``decode_levels`` (hcce / hbce): decode from the first that many levels only (None: all; ignored for cce,
    which has one level)."""
    use = None if scheme == "cce" else decode_levels
    coords01 = codec.decode(np.asarray(codes).astype(dtype, copy=False), scheme, levels, use_levels=use)
    return codec.denormalise(coords01, info)


def decode_output(output: torch.Tensor, scheme: str, levels: int, info: ModelInfo, decode_levels: int | None = None,
                  mask_threshold: float = 0.5, dtype: type = np.float64, bits: bool = False) -> DecodedOutput:
    """Decode a batch of network logits [B, 1 + 2C, h, w] (see the module docstring).

    ``dtype``: the float type the codes are decoded in (float64 for validation metrics; inference decodes in
    float32, what PnP takes). ``bits``: also return the decoded binary digits."""
    if not 0.0 < mask_threshold < 1.0:
        raise ValueError(f"mask_threshold must be in (0, 1), got {mask_threshold!r}")
    mask_prob, codes = output_probabilities(output, codec.code_channels(scheme, levels))
    xyz = decode_codes(codes, scheme, levels, info, decode_levels, dtype)  # [B, 2, h, w, 3]
    return DecodedOutput(mask_prob=mask_prob, mask=mask_prob >= mask_threshold, codes=codes,
                         front_xyz=xyz[:, 0], back_xyz=xyz[:, 1],
                         bits=codec.code_bits(codes, scheme, levels) if bits else None)
