"""The one output decoder against its inverse, the data pipeline's label encoder: xyz (mm) -> encode_labels ->
ideal logits -> decode_output -> the same xyz within the codec's quantisation, for every scheme."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hccepose.core import codec
from hccepose.core.model_info import ModelInfo
from hccepose.data import encode_labels
from hccepose.model.decode import decode_codes, decode_output, output_probabilities

INFO = ModelInfo(diameter=90.0, min_xyz=[-30.0, -20.0, -15.0], size_xyz=[60.0, 40.0, 30.0])
LEVELS = 6
EPS = 1e-6  # the ideal logits' probabilities stop this far from 0 and 1


def _surface(rng: np.random.Generator, h: int = 12, w: int = 10) -> np.ndarray:
    return INFO.min_xyz + rng.uniform(0.0, 1.0, size=(h, w, 3)) * INFO.size_xyz


def _ideal_logits(codes: np.ndarray, silhouette: np.ndarray) -> torch.Tensor:
    """Encoded codes [2, h, w, C] and a silhouette -> the logits [1, 1 + 2C, h, w] of a perfect network."""
    p = np.clip(codes, EPS, 1 - EPS)
    logit = np.log(p / (1 - p))
    mask = np.where(silhouette, 12.0, -12.0)[None]
    channels = np.concatenate([mask, np.moveaxis(logit[0], -1, 0), np.moveaxis(logit[1], -1, 0)])
    return torch.from_numpy(channels[None].astype(np.float32))


@pytest.mark.parametrize("scheme", ["hcce", "hbce", "cce"])
def test_decode_inverts_the_label_encoder(scheme):
    rng = np.random.default_rng(4)
    front, back = _surface(rng), _surface(rng)
    sil = rng.uniform(size=front.shape[:2]) < 0.7
    xyz01, codes = encode_labels(front, back, sil, INFO, scheme, LEVELS)
    assert xyz01.shape == (2, 12, 10, 3) and codes.shape == (2, 12, 10, codec.code_channels(scheme, LEVELS))
    assert not codes[:, ~sil].any() and not xyz01[:, ~sil].any()  # targets are 0 outside the silhouette
    dec = decode_output(_ideal_logits(codes, sil), scheme, LEVELS, INFO, bits=True)
    assert np.array_equal(dec.mask[0], sil) and dec.front_xyz.shape == (1, 12, 10, 3)
    # hbce decodes to bin centres (half a bin); hcce places x in its bin with the finest level, and cce is the
    # coordinate itself, both up to the probability clipping; float32 probabilities add their rounding
    bin_mm = INFO.size_xyz / 2**LEVELS
    tol = 0.5 * bin_mm if scheme == "hbce" else 1e-4 * INFO.size_xyz
    for decoded, truth in ((dec.front_xyz[0], front), (dec.back_xyz[0], back)):
        assert np.all(np.abs(decoded[sil] - truth[sil]) <= tol + 1e-9)
    assert np.array_equal(dec.bits[0], codec.code_bits(codes.astype(np.float32), scheme, LEVELS))


def test_fewer_decode_levels_stay_within_their_coarser_bin():
    rng = np.random.default_rng(5)
    front = _surface(rng)
    sil = np.ones(front.shape[:2], bool)
    _, codes = encode_labels(front, front, sil, INFO, "hcce", LEVELS)
    for k in range(1, LEVELS + 1):
        dec = decode_output(_ideal_logits(codes, sil), "hcce", LEVELS, INFO, decode_levels=k)
        assert np.all(np.abs(dec.front_xyz[0] - front) <= INFO.size_xyz / 2**k + 1e-9), k
    # cce has one level: decode_levels is ignored there
    _, cce = encode_labels(front, front, sil, INFO, "cce", LEVELS)
    a = decode_output(_ideal_logits(cce, sil), "cce", LEVELS, INFO, decode_levels=2)
    b = decode_output(_ideal_logits(cce, sil), "cce", LEVELS, INFO)
    assert np.array_equal(a.front_xyz, b.front_xyz)


def test_decoder_layout_dtype_and_threshold():
    c = codec.code_channels("hcce", 3)
    out = torch.randn(2, 1 + 2 * c, 5, 4, generator=torch.Generator().manual_seed(1)) * 3
    dec = decode_output(out, "hcce", 3, INFO, mask_threshold=0.7, dtype=np.float32)
    probs = torch.sigmoid(out).numpy()  # (torch's vectorised and scalar sigmoid may differ in the last bit)
    assert np.allclose(dec.mask_prob, probs[:, 0], rtol=0, atol=1e-7)
    assert np.array_equal(dec.mask, dec.mask_prob >= 0.7)
    assert np.allclose(dec.channel_first_codes(1), probs[1, 1:], rtol=0, atol=1e-7)  # the network's channel order
    assert dec.codes.shape == (2, 2, 5, 4, c) and dec.front_xyz.dtype == np.float32 and dec.bits is None
    _, codes = output_probabilities(out, c)
    wide = decode_codes(codes, "hcce", 3, INFO)  # float64 by default
    assert wide.dtype == np.float64 and np.allclose(wide[:, 1], dec.back_xyz, atol=1e-4)
    with pytest.raises(ValueError, match="mask_threshold"):
        decode_output(out, "hcce", 3, INFO, mask_threshold=1.0)
    with pytest.raises(ValueError, match="network output must have shape"):
        decode_output(out, "hcce", 4, INFO)
