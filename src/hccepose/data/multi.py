"""Crops of several objects for one shared network (``hccepose train --shared``).

:class:`MultiObjectCropDataset` holds one :class:`~hccepose.data.dataset.CropDataset` per object (each with its
own mesh, models_info box and symmetry-canonical labels) and visits the objects in turn: stream index ``k`` is
object ``k mod N``, so every epoch of the step sampler's stream sees each object equally often (as often as
the object with the most instances has instances), whatever the objects' instance counts. An object with fewer
instances goes round its list several times per epoch, each round as a new epoch of its own dataset (a new DZI
jitter and augmentation draw). A sample is the object dataset's, plus ``object_index`` (int64): the object's
position in the list, which is its index in the shared network.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from hccepose.data.dataset import CropDataset


class MultiObjectCropDataset(Dataset):
    """Balanced crops of several objects; index it as a CropDataset (an int or an ``(epoch, index)`` pair)."""

    def __init__(self, datasets: Sequence[CropDataset]) -> None:
        if not datasets:
            raise ValueError("MultiObjectCropDataset needs at least one object's CropDataset")
        self.datasets = list(datasets)
        self.longest = max(len(d) for d in self.datasets)

    def __len__(self) -> int:
        return len(self.datasets) * self.longest

    def locate(self, index: int, epoch: int = 0) -> tuple[int, int, int]:
        """Stream index ``index`` of ``epoch`` -> (object position, that object's epoch, its instance index)."""
        n_obj = len(self.datasets)
        if not 0 <= index < len(self):
            raise IndexError(f"MultiObjectCropDataset index {index} out of range 0 .. {len(self) - 1}")
        k, j = index % n_obj, index // n_obj
        n = len(self.datasets[k])
        rounds = -(-self.longest // n)  # rounds of this object's list per epoch of the stream
        return k, epoch * rounds + j // n, j % n

    def __getitem__(self, key: int | tuple[int, int]) -> dict:
        epoch, index = (0, key) if np.isscalar(key) else (int(key[0]), int(key[1]))
        k, inner_epoch, inner = self.locate(int(index), epoch)
        sample = self.datasets[k][(inner_epoch, inner)]
        sample["object_index"] = torch.tensor(k, dtype=torch.long)
        return sample

    @property
    def skipped(self) -> int:
        """Unreadable instances skipped so far (in this process), over all objects."""
        return sum(d.skipped for d in self.datasets)
