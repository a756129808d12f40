"""hccepose.core.codec: HCCE / HBCE / CCE encodings, numpy and torch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hccepose.core import codec
from hccepose.core.model_info import ModelInfo


def _coords(n: int = 2000, seed: int = 0) -> np.ndarray:
    x = np.random.default_rng(seed).random((n, 3))
    x[:4] = [[0.0, 1.0, 0.5], [0.25, 0.75, 0.125], [1.0, 0.0, 0.999999], [1e-9, 0.5 - 1e-12, 0.5 + 1e-12]]
    return x


@pytest.mark.parametrize("scheme", codec.SCHEMES)
@pytest.mark.parametrize("levels", [1, 3, 8])
def test_round_trip_within_half_a_bin(scheme: str, levels: int) -> None:
    x = _coords()
    codes = codec.encode(x, scheme, levels)
    assert codes.shape == (len(x), codec.code_channels(scheme, levels))
    for subbin in (False, True):
        err = np.abs(codec.decode(codes, scheme, levels, subbin=subbin) - x).max()
        if scheme == "cce":
            assert err == 0.0
        else:
            assert err <= 2.0 ** -(levels + 1) + 1e-12


def test_code_channels() -> None:
    assert codec.code_channels("hcce", 8) == 24
    assert codec.code_channels("hbce", 5) == 15
    assert codec.code_channels("cce", 8) == 3


def test_hcce_values_follow_eq3() -> None:
    # f1 = x, f2 = f1(2 - 2x) for x >= 0.5, ...: x = 0.3 -> 0.3, 0.6, 0.8, 0.4
    c = codec.encode(np.array([0.3, 0.7, 0.0]), "hcce", 4)
    np.testing.assert_allclose(c[:4], [0.3, 0.6, 0.8, 0.4], atol=1e-12)
    np.testing.assert_allclose(c[4:8], [0.7, 0.6, 0.8, 0.4], atol=1e-12)  # mirror image of 0.3
    np.testing.assert_allclose(c[8:], [0.0, 0.0, 0.0, 0.0])


def test_hcce_digits_are_binary_expansion() -> None:
    x = np.random.default_rng(1).random((5000, 3))
    bits = codec.code_bits(codec.encode(x, "hcce", 8), "hcce", 8)
    expected = codec.coords_to_bits(x, 8)
    assert np.array_equal(bits, expected)
    assert np.array_equal(codec.code_bits(codec.encode(x, "hbce", 8), "hbce", 8), expected)
    # the expansion itself: sum_i B_i 2^-i = floor(x 2^L) / 2^L
    value = (expected.reshape(-1, 3, 8) * 0.5 ** np.arange(1, 9)).sum(-1)
    np.testing.assert_allclose(value, np.floor(x * 256) / 256, atol=1e-15)
    assert set(np.unique(bits)) == {0.0, 1.0}


def test_hcce_continuous_hbce_jumps() -> None:
    L = 8
    x = np.linspace(0.0, 1.0, 20001)
    pts = np.stack([x, x[::-1], x], axis=-1)
    dx = x[1] - x[0]
    lip = 2.0 ** np.arange(L)  # level i changes at most 2^(i-1) |dx|
    steps = np.abs(np.diff(codec.encode(pts, "hcce", L), axis=0)).reshape(-1, 3, L)
    assert np.all(steps <= lip * dx * (1 + 1e-9) + 1e-12)
    assert steps.max() > 0.99 * 2 ** (L - 1) * dx  # the bound is reached (finest level slope)
    hb = np.abs(np.diff(codec.encode(pts, "hbce", L), axis=0))
    assert hb.max() == 1.0  # binary codes jump by a whole unit


def test_subbin_exact_on_clean_codes() -> None:
    x = np.random.default_rng(2).random((5000, 3))
    for levels in (2, 8, 12):
        d = codec.decode(codec.encode(x, "hcce", levels), "hcce", levels, subbin=True)
        assert np.abs(d - x).max() < 1e-9


def test_use_levels_ignores_the_finer_levels() -> None:
    x = np.random.default_rng(4).random((3000, 3))
    noisy = codec.encode(x, "hcce", 8)
    noisy_levels = noisy.reshape(-1, 3, 8)
    noisy_levels[..., 3:] = np.random.default_rng(5).random(noisy_levels[..., 3:].shape)  # levels 4-8: noise
    noisy = noisy_levels.reshape(-1, 24)
    clean3 = codec.decode(codec.encode(x, "hcce", 3), "hcce", 3)
    assert np.array_equal(codec.decode(noisy, "hcce", 8, use_levels=3), clean3)  # exact: only levels 1-3 read
    assert np.abs(clean3 - x).max() < 1e-9
    assert np.abs(codec.decode(noisy, "hcce", 8) - x).max() > 0.05  # all levels: the noise spoils the decode
    assert np.array_equal(codec.decode(noisy, "hcce", 8, use_levels=8), codec.decode(noisy, "hcce", 8))
    bits = codec.encode(x, "hbce", 8)
    assert np.array_equal(codec.decode(bits, "hbce", 8, use_levels=2), codec.decode(bits[:, [0, 1, 8, 9, 16, 17]],
                                                                                     "hbce", 2))
    for bad in (0, 9, True):
        with pytest.raises(ValueError, match="use_levels"):
            codec.decode(noisy, "hcce", 8, use_levels=bad)


def test_hcce_single_level_flip_near_boundary_is_small() -> None:
    # x just below 1/2: flipping the mis-binarised level 1 moves x to the mirror point just above 1/2
    x = np.array([[0.5 - 1e-4, 0.25 - 1e-4, 0.75 + 1e-4]])
    c = codec.encode(x, "hcce", 8)
    c[0, [0, 9, 17]] = 1.0 - c[0, [0, 9, 17]]  # x level 1, y level 2, z level 2 pushed over 1/2
    c = np.clip(c, 0, 1)
    assert np.abs(codec.decode(c, "hcce", 8, subbin=True) - x).max() < 1e-3


def test_numpy_equals_torch() -> None:
    x = _coords(500, seed=3)
    xt = torch.tensor(x)
    for scheme in codec.SCHEMES:
        c = codec.encode(x, scheme, 6)
        ct = codec.encode(xt, scheme, 6)
        assert isinstance(ct, torch.Tensor) and ct.dtype == torch.float64
        assert np.array_equal(ct.numpy(), c)
        noisy = np.clip(c + np.random.default_rng(4).normal(0, 0.05, c.shape), 0, 1)
        for subbin in (False, True):
            d = codec.decode(noisy, scheme, 6, subbin=subbin)
            dt = codec.decode(torch.tensor(noisy), scheme, 6, subbin=subbin)
            assert np.array_equal(dt.numpy(), d)
        assert np.array_equal(codec.code_bits(torch.tensor(noisy), scheme, 6).numpy(),
                              codec.code_bits(noisy, scheme, 6))
    assert np.array_equal(codec.coords_to_bits(xt, 5).numpy(), codec.coords_to_bits(x, 5))
    c32 = codec.encode(xt.float(), "hcce", 8)
    assert c32.dtype == torch.float32
    assert torch.allclose(c32.double(), torch.tensor(codec.encode(x, "hcce", 8)), atol=1e-4)


def test_torch_encode_gradient() -> None:
    x = torch.tensor([[0.3, 0.6, 0.1]], dtype=torch.float64, requires_grad=True)
    c = codec.encode(x, "hcce", 4)
    c[0, 3].backward()  # level 4 of x = 0.3: 0.3 -> 0.6 -> 0.8 -> 0.4, slopes +2, -2, -2 -> d/dx = +8
    assert x.grad[0, 0].item() == pytest.approx(8.0)
    assert x.grad[0, 1].item() == 0.0


def test_normalise_round_trip() -> None:
    info = ModelInfo(diameter=100.0, min_xyz=np.array([-10.0, -20.0, -30.0]), size_xyz=np.array([20.0, 40.0, 60.0]))
    corners = np.array([[-10.0, -20.0, -30.0], [10.0, 20.0, 30.0], [0.0, 0.0, 0.0]])
    n = codec.normalise(corners, info)
    np.testing.assert_allclose(n, [[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5]])
    np.testing.assert_allclose(codec.denormalise(n, info), corners)
    nt = codec.normalise(torch.tensor(corners, dtype=torch.float32), info)
    assert nt.dtype == torch.float32 and np.allclose(nt.numpy(), n)
    bad = ModelInfo(diameter=1.0, min_xyz=np.zeros(3), size_xyz=np.array([1.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="positive size"):
        codec.normalise(corners, bad)


def test_bad_input_raises() -> None:
    x = np.zeros((4, 3))
    with pytest.raises(ValueError, match=r"coords must have shape \[\.\.\., 3\]"):
        codec.encode(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="unknown code scheme 'gray'"):
        codec.encode(x, "gray")
    with pytest.raises(ValueError, match="levels must be an integer >= 1"):
        codec.encode(x, "hcce", 0)
    with pytest.raises(ValueError, match="levels must be an integer >= 1"):
        codec.decode(np.zeros((4, 24)), "hcce", 2.5)
    with pytest.raises(ValueError, match=r"codes must have shape \[\.\.\., 24\]"):
        codec.decode(np.zeros((4, 23)), "hcce", 8)
    with pytest.raises(ValueError, match=r"codes must have shape \[\.\.\., 3\]"):
        codec.decode(np.zeros((4, 24)), "cce", 8)
    with pytest.raises(ValueError, match=r"codes must have shape"):
        codec.code_bits(torch.zeros(4, 10), "hbce", 8)


def test_image_shaped_and_float32_inputs() -> None:
    x = np.random.default_rng(5).random((2, 5, 7, 3)).astype(np.float32)
    c = codec.encode(x, "hcce", 8)
    assert c.shape == (2, 5, 7, 24) and c.dtype == np.float32
    d = codec.decode(c, "hcce", 8)
    assert d.shape == x.shape and d.dtype == np.float32
    assert np.abs(d - x).max() < 1e-4  # float32 sub-bin decoding: tent-map rounding grows by 2 per level
    assert codec.code_bits(c, "hcce", 8).shape == (2, 5, 7, 24)
    np.testing.assert_allclose(codec.encode(x.astype(np.float64), "hcce", 8), c, atol=1e-4)
