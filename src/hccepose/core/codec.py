"""Coordinate encodings: HCCE (the method), HBCE and CCE (ablations).

Coordinates are object coordinates normalised per axis to [0, 1] with the models_info box
(:func:`normalise` / :func:`denormalise`). Codes have the last axis ordered ``[x1..xL, y1..yL, z1..zL]``.

- ``hcce`` (paper Eq. 3): level 1 is x; ``f_i(x) = f_{i-1}(2x)`` for x < 1/2 and ``f_{i-1}(2 - 2x)`` otherwise.
  Equivalently level i is level 1 after i-1 steps of the tent map ``m(x) = 1 - |2x - 1|``: triangle waves of
  doubling frequency, continuous in x. Decoding (Eq. 4) binarises ``g(t) = t >= 1/2`` and undoes the mirroring,
  ``B_1 = g(C_1)``, ``B_i = g(C_i) xor B_{i-1}``.
- ``hbce``: the binary digits of x, one per level.
- ``cce``: the coordinate itself (one level, whatever ``levels`` says).

Bin-centre decoding gives ``x = sum_i B_i 2^-i + 2^-(L+1)``. Sub-bin decoding (hcce only) uses the continuous
finest level: bits ``B_1..B_{L-1}`` fix a segment of width ``w = 2^-(L-1)`` on which ``C_L`` is linear, rising
when ``B_{L-1} = 0`` and falling otherwise, so ``x = start + w C_L`` (rising) or ``start + w (1 - C_L)``.
``benchmarks/codec.py`` measures it against bin-centre decoding on noisy codes; see ``DEFAULT_SUBBIN``.

Every function takes numpy arrays (or anything ``np.asarray`` accepts) or torch tensors and returns the same
kind; each scheme is written once, over a small namespace shim (:class:`_Ops`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

SCHEMES = ("hcce", "hbce", "cce")

#: Default of ``decode(..., subbin=None)``; chosen from benchmarks/codec.py (see its docstring for figures).
DEFAULT_SUBBIN = True


class _Ops:
    """The few array functions the codecs need, bound to numpy or to torch."""

    def __init__(self, x: Any) -> None:
        self.torch = None
        if type(x).__module__.startswith("torch"):
            import torch

            self.torch = torch

    def asfloat(self, x: Any) -> Any:
        if self.torch is not None:
            return x if x.is_floating_point() else x.to(self.torch.get_default_dtype())
        x = np.asarray(x)
        return x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float64)

    def clip(self, x: Any, lo: float, hi: float) -> Any:
        return x.clamp(lo, hi) if self.torch is not None else np.clip(x, lo, hi)

    def floor(self, x: Any) -> Any:
        return self.torch.floor(x) if self.torch is not None else np.floor(x)

    def abs(self, x: Any) -> Any:
        return self.torch.abs(x) if self.torch is not None else np.abs(x)

    def where(self, c: Any, a: Any, b: Any) -> Any:
        return self.torch.where(c, a, b) if self.torch is not None else np.where(c, a, b)

    def stack(self, xs: list, axis: int) -> Any:
        return self.torch.stack(xs, dim=axis) if self.torch is not None else np.stack(xs, axis=axis)

    def cumsum(self, x: Any, axis: int) -> Any:
        return self.torch.cumsum(x, dim=axis) if self.torch is not None else np.cumsum(x, axis=axis)

    def sum(self, x: Any, axis: int) -> Any:
        return x.sum(dim=axis) if self.torch is not None else x.sum(axis=axis)

    def ge_half(self, x: Any) -> Any:
        """g(t) = t >= 1/2 as 0/1 in x's float dtype."""
        g = x >= 0.5
        return g.to(x.dtype) if self.torch is not None else g.astype(x.dtype)

    def like(self, values: Any, ref: Any) -> Any:
        """A constant array with ref's dtype (and device)."""
        if self.torch is not None:
            return self.torch.as_tensor(np.asarray(values), dtype=ref.dtype, device=ref.device)
        return np.asarray(values, dtype=ref.dtype)


def _check_scheme(scheme: str, levels: int) -> None:
    if scheme not in SCHEMES:
        raise ValueError(f"unknown code scheme {scheme!r}; expected one of {SCHEMES}")
    if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 1:
        raise ValueError(f"levels must be an integer >= 1, got {levels!r}")


def _check_last(x: Any, n: int, name: str) -> None:
    shape = tuple(x.shape)
    if len(shape) == 0 or shape[-1] != n:
        raise ValueError(f"{name} must have shape [..., {n}], got {shape}")


def code_channels(scheme: str, levels: int) -> int:
    """Channels per surface: 3*levels for hcce/hbce, 3 for cce."""
    _check_scheme(scheme, levels)
    return 3 if scheme == "cce" else 3 * int(levels)


def _levels_last(x: Any, levels: int) -> Any:
    """[..., 3*L] -> [..., 3, L]."""
    return x.reshape(tuple(x.shape[:-1]) + (3, levels))


def _flatten_levels(x: Any) -> Any:
    """[..., 3, L] -> [..., 3*L]."""
    return x.reshape(tuple(x.shape[:-2]) + (x.shape[-2] * x.shape[-1],))


def _bin_index_bits(ops: _Ops, x: Any, levels: int) -> Any:
    """Binary digits [..., L] of the bin index clip(floor(x 2^L), 0, 2^L - 1) of x in [0, 1]."""
    idx = ops.clip(ops.floor(x * float(2**levels)), 0.0, float(2**levels - 1))
    digits = []
    for i in range(1, levels + 1):
        q = ops.floor(idx / float(2 ** (levels - i)))
        digits.append(q - 2.0 * ops.floor(q / 2.0))
    return ops.stack(digits, axis=-1)


def coords_to_bits(coords: Any, levels: int = 8) -> Any:
    """[..., 3] coordinates in [0, 1] -> [..., 3*levels] their binary expansion (0/1, float), x=1 -> all ones."""
    _check_scheme("hbce", levels)
    ops = _Ops(coords)
    x = ops.asfloat(coords)
    _check_last(x, 3, "coords")
    return _flatten_levels(_bin_index_bits(ops, ops.clip(x, 0.0, 1.0), levels))


def encode(coords: Any, scheme: str = "hcce", levels: int = 8) -> Any:
    """[..., 3] coordinates in [0, 1] (clipped) -> codes [..., code_channels(scheme, levels)].

    hcce is differentiable (torch autograd) in the coordinates; hbce is piecewise constant.
    """
    _check_scheme(scheme, levels)
    ops = _Ops(coords)
    x = ops.asfloat(coords)
    _check_last(x, 3, "coords")
    x = ops.clip(x, 0.0, 1.0)
    if scheme == "cce":
        return x
    if scheme == "hbce":
        return _flatten_levels(_bin_index_bits(ops, x, levels))
    out = [x]
    for _ in range(levels - 1):
        out.append(1.0 - ops.abs(2.0 * out[-1] - 1.0))
    return _flatten_levels(ops.stack(out, axis=-1))


def _bits(ops: _Ops, c: Any, scheme: str) -> Any:
    """Decoded digits [..., 3, L] from codes [..., 3, L] (hcce: Eq. 4, a running xor)."""
    g = ops.ge_half(c)
    if scheme == "hcce":
        s = ops.cumsum(g, axis=-1)
        return s - 2.0 * ops.floor(s / 2.0)
    return g


def code_bits(codes: Any, scheme: str = "hcce", levels: int = 8) -> Any:
    """The decoded binary digits B_i, [..., 3*levels] (0/1 in the codes' float dtype).

    cce: the binary expansion of the (clipped) decoded coordinate.
    """
    _check_scheme(scheme, levels)
    ops = _Ops(codes)
    c = ops.asfloat(codes)
    _check_last(c, code_channels(scheme, levels), "codes")
    if scheme == "cce":
        return _flatten_levels(_bin_index_bits(ops, ops.clip(c, 0.0, 1.0), levels))
    return _flatten_levels(_bits(ops, _levels_last(c, levels), scheme))


def decode(codes: Any, scheme: str = "hcce", levels: int = 8, subbin: bool | None = None,
           use_levels: int | None = None) -> Any:
    """Codes [..., code_channels(scheme, levels)] -> coordinates [..., 3] in [0, 1].

    ``subbin`` (hcce only; ``None`` = :data:`DEFAULT_SUBBIN`): place x inside its finest segment with the
    continuous value of level L instead of returning the bin centre. hbce codes carry no sub-bin information
    and always decode to bin centres; cce decodes to the clipped code.
    ``use_levels`` (hcce/hbce; ``None`` = all): decode from the first ``use_levels`` levels only, ignoring the
    finer ones (for a network whose fine levels are still noise: see ``hccepose.train.loop.select_decode_levels``).
    """
    _check_scheme(scheme, levels)
    ops = _Ops(codes)
    c = ops.asfloat(codes)
    _check_last(c, code_channels(scheme, levels), "codes")
    if scheme == "cce":
        return ops.clip(c, 0.0, 1.0)
    c = _levels_last(c, levels)
    if use_levels is not None:
        if isinstance(use_levels, bool) or not 1 <= int(use_levels) <= levels:
            raise ValueError(f"use_levels must be in [1, {levels}], got {use_levels!r}")
        levels = int(use_levels)
        c = c[..., :levels]
    bits = _bits(ops, c, scheme)
    weights = ops.like(0.5 ** np.arange(1, levels + 1), c)
    if subbin is None:
        subbin = DEFAULT_SUBBIN
    if scheme == "hcce" and subbin:
        finest = ops.clip(c[..., -1], 0.0, 1.0)
        if levels == 1:
            return finest
        start = ops.sum(bits[..., :-1] * weights[:-1], axis=-1)
        falling = bits[..., -2] > 0.5
        return start + 0.5 ** (levels - 1) * ops.where(falling, 1.0 - finest, finest)
    return ops.sum(bits * weights, axis=-1) + 0.5 ** (levels + 1)


def _box(info: Any, ref: Any, ops: _Ops) -> tuple[Any, Any]:
    lo = np.asarray(info.min_xyz, dtype=np.float64).reshape(3)
    size = np.asarray(info.size_xyz, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(size))) or np.any(size <= 0):
        raise ValueError(f"model info box must be finite with positive size, got min={lo}, size={size}")
    return ops.like(lo, ref), ops.like(size, ref)


def normalise(xyz_mm: Any, info: Any) -> Any:
    """Object coordinates (mm) [..., 3] -> [0, 1] per axis with info.min_xyz / info.size_xyz (not clipped)."""
    ops = _Ops(xyz_mm)
    x = ops.asfloat(xyz_mm)
    _check_last(x, 3, "xyz_mm")
    lo, size = _box(info, x, ops)
    return (x - lo) / size


def denormalise(coords01: Any, info: Any) -> Any:
    """[0, 1] coordinates [..., 3] -> object coordinates in mm (inverse of :func:`normalise`)."""
    ops = _Ops(coords01)
    x = ops.asfloat(coords01)
    _check_last(x, 3, "coords01")
    lo, size = _box(info, x, ops)
    return x * size + lo
