"""The training / validation crop dataset: image crop + DZI + augmentation in, network targets out.

A sample of instance ``index`` in epoch ``epoch`` depends only on ``(seed, epoch, index)``: its randomness
(DZI jitter, augmentation) is drawn from ``np.random.default_rng([seed, epoch, index])``, so it does not
matter which worker makes it or in which order. Index the dataset with an int (epoch 0) or with an
``(epoch, index)`` pair (what :class:`~hccepose.data.sampler.StepSampler` yields).

Sample (a dict of tensors; ``S`` = input size, ``h = w`` = output size, ``C`` = code channels per surface):

- ``image`` float32 [3, S, S], ImageNet-normalised (:func:`hccepose.core.images.normalise_images`);
- ``mask`` float32 [h, w] in {0, 1}: the rendered silhouette AND the dataset's mask_visib (the visible mask);
- ``front_codes`` / ``back_codes`` float32 [C, h, w]: ``codec.encode(normalise(xyz))`` inside the rendered
  silhouette, 0 outside (:func:`encode_labels`; the inverse: :func:`hccepose.model.decode.decode_output`);
  ``front_xyz`` / ``back_xyz`` float32 [3, h, w] the normalised coordinates;
  ``label_mask`` float32 [h, w] the rendered silhouette (where the codes are defined);
- ``meta``: ``scene_id``, ``im_id``, ``gt_id``, ``obj_id`` (int64), ``index``, ``epoch``, ``K`` [3, 3],
  ``crop`` [3] = (cx, cy, side), ``R`` [3, 3], ``t`` [3] (float64; the GT pose, not the label pose).

With ``cache_images`` every process that loads samples (each worker, or the training process) keeps the
decoded images (and bit-packed masks) it has read, so an epoch's later passes skip the decoding: about 1 MB
per 640 x 480 image per process.

Targets are rendered by :func:`hccepose.render.render_labels` at the same :class:`CropBox` as the RGB crop, at
output resolution, under the symmetry-canonical pose. An unreadable image or mask is a logged skip: the
sample is replaced by the next instance (deterministically), up to ``max_retries`` times.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from hccepose.bop.errors import BopFormatError
from hccepose.bop.images import read_mask, read_rgb
from hccepose.core import codec
from hccepose.core.crops import warp_image, warp_mask
from hccepose.core.errors import RunError
from hccepose.core.geometry import CropBox
from hccepose.core.images import normalise_images
from hccepose.core.model_info import ModelInfo
from hccepose.data.augment import augment, build_augmentation
from hccepose.data.crops import dzi_crop
from hccepose.data.instances import TrainInstance
from hccepose.mesh import Mesh
from hccepose.render import render_labels

log = logging.getLogger(__name__)


@dataclass
class CropSettings:
    """How crops are made: sizes, codec, DZI jitter and augmentation (training) or neither (validation).

    The defaults are the paper's, the same as ``TrainConfig``'s (a test holds them equal); a training run
    builds its settings from its config (``hccepose.train.setup.crop_settings``)."""

    input_size: int = 256
    output_size: int = 128
    scheme: str = "hcce"
    levels: int = 8
    crop_scale: float = 1.5
    dzi: bool = True
    dzi_shift: float = 0.25
    dzi_scale: tuple[float, float] = (0.75, 1.25)
    augment: bool = True
    augment_p: float = 0.8
    cache_images: bool = False


def encode_labels(front_xyz: np.ndarray, back_xyz: np.ndarray, silhouette: np.ndarray, info: ModelInfo,
                  scheme: str, levels: int) -> tuple[np.ndarray, np.ndarray]:
    """The network targets of rendered front/back coordinates (mm, [h, w, 3]) inside ``silhouette`` [h, w]:
    (normalised coordinates [2, h, w, 3], codes [2, h, w, C]) for (front, back), both 0 outside it.

    The inverse is :func:`hccepose.model.decode.decode_output` on the codes' logits (to the codec's
    quantisation)."""
    sil = np.asarray(silhouette, dtype=bool)[..., None]
    xyz = [np.where(sil, codec.normalise(np.asarray(m, np.float64), info), 0.0) for m in (front_xyz, back_xyz)]
    codes = [np.where(sil, codec.encode(x, scheme, levels), 0.0) for x in xyz]
    return np.stack(xyz), np.stack(codes)


class CropDataset(Dataset):
    """Crops of one object's instances with their code targets (see the module docstring)."""

    def __init__(self, instances: Sequence[TrainInstance], mesh: Mesh, info: ModelInfo,
                 settings: CropSettings | None = None, seed: int = 0, max_retries: int = 10) -> None:
        if len(instances) == 0:
            raise ValueError("CropDataset needs at least one instance")
        self.instances = list(instances)
        self.mesh = mesh
        self.info = info
        self.settings = settings or CropSettings()
        self.seed = int(seed)
        self.max_retries = int(max_retries)
        codec.code_channels(self.settings.scheme, self.settings.levels)  # validates scheme / levels
        self._chain = (build_augmentation(self.settings.augment_p, self.settings.input_size) if self.settings.augment
                       else None)
        self.skipped = 0
        self._rgb_cache: dict[str, np.ndarray] = {}
        self._mask_cache: dict[str, tuple[np.ndarray, tuple[int, int]]] = {}

    def __len__(self) -> int:
        return len(self.instances)

    def __getitem__(self, key: int | tuple[int, int]) -> dict:
        epoch, index = (0, key) if np.isscalar(key) else (int(key[0]), int(key[1]))
        index = int(index)
        for attempt in range(self.max_retries + 1):
            i = (index + attempt) % len(self.instances)
            try:
                return self.sample(i, epoch)
            except (OSError, BopFormatError, ValueError) as exc:
                self.skipped += 1
                inst = self.instances[i]
                log.warning("skipping instance %d (scene %d, image %d, gt %d): %s", i, inst.scene_id, inst.im_id,
                            inst.gt_id, exc)
        raise RunError(f"CropDataset: {self.max_retries + 1} consecutive unreadable instances from index "
                           f"{index}; see the warnings above")

    def _read(self, inst: TrainInstance) -> tuple[np.ndarray, np.ndarray]:
        """The instance's RGB image and visible mask, from the per-process cache when ``cache_images`` is on
        (images decoded once; masks kept bit-packed, 1/8 of a bool image)."""
        if not self.settings.cache_images:
            return read_rgb(inst.rgb_path), read_mask(inst.mask_visib_path)
        rgb = self._rgb_cache.get(inst.rgb_path)
        if rgb is None:
            rgb = self._rgb_cache[inst.rgb_path] = read_rgb(inst.rgb_path)
        packed = self._mask_cache.get(inst.mask_visib_path)
        if packed is None:
            mask = read_mask(inst.mask_visib_path)
            packed = self._mask_cache[inst.mask_visib_path] = (np.packbits(mask, axis=None), mask.shape)
        bits, shape = packed
        return rgb, np.unpackbits(bits, count=shape[0] * shape[1]).reshape(shape).astype(bool)

    def rng(self, index: int, epoch: int = 0) -> np.random.Generator:
        """The generator of sample (epoch, index)."""
        return np.random.default_rng([self.seed, int(epoch), int(index)])

    def crop_box(self, index: int, epoch: int = 0) -> tuple[CropBox, np.random.Generator | None]:
        """The CropBox sample (epoch, index) uses (jittered when DZI is on)."""
        s = self.settings
        rng = self.rng(index, epoch) if s.dzi else None
        return dzi_crop(self.instances[index].bbox_visib, rng, s.crop_scale, s.dzi_shift, s.dzi_scale), rng

    def sample(self, index: int, epoch: int = 0) -> dict:
        """Sample (epoch, index), raising on unreadable files (``__getitem__`` turns that into a skip)."""
        s = self.settings
        inst = self.instances[index]
        crop, rng = self.crop_box(index, epoch)
        rgb, mask_visib = self._read(inst)
        if mask_visib.shape != rgb.shape[:2]:
            raise BopFormatError(f"{inst.mask_visib_path}: mask shape {mask_visib.shape} differs from the image's "
                                 f"{rgb.shape[:2]}")
        image = warp_image(rgb, crop, s.input_size)
        if self._chain is not None:
            image = augment(self._chain, image, rng if rng is not None else self.rng(index, epoch))
        visib = warp_mask(mask_visib, crop, s.output_size)
        labels = render_labels(self.mesh, self.info, inst.K, inst.R, inst.t, crop, s.output_size)
        sil = np.asarray(labels.mask, dtype=bool)
        xyz, codes = encode_labels(labels.front_xyz, labels.back_xyz, sil, self.info, s.scheme, s.levels)

        def chw(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1), dtype=np.float32))

        return {
            "image": normalise_images(torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))),
            "mask": torch.from_numpy((sil & visib).astype(np.float32)),
            "label_mask": torch.from_numpy(sil.astype(np.float32)),
            "front_codes": chw(codes[0]),
            "back_codes": chw(codes[1]),
            "front_xyz": chw(xyz[0]),
            "back_xyz": chw(xyz[1]),
            "meta": {
                "scene_id": torch.tensor(inst.scene_id), "im_id": torch.tensor(inst.im_id),
                "gt_id": torch.tensor(inst.gt_id), "obj_id": torch.tensor(inst.obj_id),
                "index": torch.tensor(index), "epoch": torch.tensor(epoch),
                "K": torch.from_numpy(inst.K.copy()),
                "crop": torch.tensor([crop.cx, crop.cy, crop.side], dtype=torch.float64),
                "R": torch.from_numpy(inst.R.copy()), "t": torch.from_numpy(inst.t.copy()),
            },
        }


def worker_init(_worker_id: int) -> None:
    """DataLoader worker setup: one torch thread per worker (the workers are the parallelism).

    OpenCV's thread count is left alone: ``cv2.setNumThreads`` in a forked child whose parent already ran a
    parallel OpenCV call deadlocks (it tears down the parent's thread pool), while plain OpenCV calls are fine.
    """
    torch.set_num_threads(1)
