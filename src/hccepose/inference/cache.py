"""A memory of network outputs (:class:`OutputCache`), for an Estimator that sees the same crops again: settings
that act after the network (the PnP's strategy, thresholds, ...) then reuse its outputs instead of running it.
Pass one as ``Estimator(..., output_cache=OutputCache(max_bytes))``."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np


class OutputCache:
    """Network outputs keyed by (object id, crop batch shape, SHA-1 of the crop bytes and of each per-crop extra,
    e.g. a shared network's object indices). Holds at most ``max_bytes`` of outputs: once full, new outputs are
    not kept (the ones kept stay). Arrays go in and come out as copies, so a caller may change what it gets."""

    def __init__(self, max_bytes: int):
        if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes < 0:
            raise ValueError(f"max_bytes must be an integer >= 0, got {max_bytes!r}")
        self.max_bytes = max_bytes
        self.nbytes = 0
        self.hits = 0
        self._outputs: dict[tuple, tuple[np.ndarray, ...]] = {}

    @staticmethod
    def key(obj_id: int, crops: np.ndarray, extras: Sequence[np.ndarray | None] = ()) -> tuple:
        """The key of one network call: its object, its crops (uint8 [B, S, S, 3]) and per-crop extras (None: none
        given)."""
        digest = hashlib.sha1(np.ascontiguousarray(crops).tobytes())
        for extra in extras:
            digest.update(b"-" if extra is None else np.ascontiguousarray(extra).tobytes())
        return int(obj_id), tuple(crops.shape), digest.hexdigest()

    def get(self, key: tuple) -> tuple[np.ndarray, ...] | None:
        """Copies of the outputs stored under ``key``, or None."""
        if key not in self._outputs:
            return None
        self.hits += 1
        return tuple(a.copy() for a in self._outputs[key])

    def put(self, key: tuple, outputs: Sequence[np.ndarray]) -> None:
        """Keep copies of ``outputs`` under ``key`` when they fit in what is left of ``max_bytes``."""
        size = sum(a.nbytes for a in outputs)
        if key not in self._outputs and self.nbytes + size <= self.max_bytes:
            self._outputs[key] = tuple(np.array(a, copy=True) for a in outputs)
            self.nbytes += size

    def __len__(self) -> int:
        return len(self._outputs)
