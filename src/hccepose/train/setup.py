"""What a run is made of, from its TrainConfig: the network config, the object's mesh and ModelInfo, and the
training / validation crop datasets."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from hccepose.bop import BopDataset
from hccepose.bop.models_dir import load_models_dir
from hccepose.config import TrainConfig
from hccepose.core.model_info import ModelInfo
from hccepose.data import CropDataset, CropSettings, collect_instances
from hccepose.mesh import Mesh
from hccepose.model import NetworkConfig
from hccepose.model.network import PRESETS


def network_config(cfg: TrainConfig) -> NetworkConfig:
    """The preset's NetworkConfig with cfg's sizes / levels / scheme / ``network`` overrides applied."""
    if cfg.preset not in PRESETS:
        raise ValueError(f"TrainConfig.preset must be one of {sorted(PRESETS)}, got {cfg.preset!r}")
    changes: dict[str, Any] = {k: getattr(cfg, k) for k in ("input_size", "output_size", "levels", "scheme")
                               if getattr(cfg, k) is not None}
    if cfg.input_size is not None and cfg.output_size is None:
        changes["output_size"] = cfg.input_size // 2
    names = {f.name for f in dataclasses.fields(NetworkConfig)}
    bad = sorted(set(cfg.network) - names)
    if bad:
        raise ValueError(f"TrainConfig.network: unknown NetworkConfig field(s) {bad}; known: {sorted(names)}")
    changes.update(cfg.network)
    return dataclasses.replace(PRESETS[cfg.preset], **changes)


def crop_settings(cfg: TrainConfig, net: NetworkConfig, train: bool) -> CropSettings:
    """The crops of ``net`` with cfg's data settings: DZI, augmentation and the image cache only for training."""
    return CropSettings(input_size=net.input_size, output_size=net.output_size, scheme=net.scheme, levels=net.levels,
                        crop_scale=cfg.crop_scale, dzi=cfg.dzi and train, dzi_shift=cfg.dzi_shift,
                        dzi_scale=tuple(cfg.dzi_scale), augment=cfg.augment and train, augment_p=cfg.augment_p,
                        cache_images=cfg.cache_images and train)


def load_object(dataset: BopDataset, obj_id: int) -> tuple[Mesh, ModelInfo]:
    """The mesh and ModelInfo of obj_id from the dataset's models/ folder (ValueError naming the folder)."""
    meshes, infos = load_models_dir(dataset.models_dir)
    if obj_id not in meshes or obj_id not in infos:
        raise ValueError(f"{dataset.models_dir}: no model for obj_id {obj_id} (found {sorted(meshes)})")
    return meshes[obj_id], infos[obj_id]


def build_datasets(cfg: TrainConfig, net: NetworkConfig, mesh: Mesh, info: ModelInfo,
                   dataset: BopDataset) -> tuple[CropDataset, CropDataset | None]:
    """Training crops (DZI + augmentation) and validation crops (neither; None when no validation set)."""
    val_scenes = set(cfg.val_scenes)
    if cfg.scenes is not None and val_scenes & set(cfg.scenes):
        raise ValueError(f"TrainConfig: validation scenes {sorted(val_scenes & set(cfg.scenes))} are also "
                         f"training scenes")
    if cfg.val_split is not None and cfg.val_split == cfg.split and not val_scenes:
        raise ValueError(f"TrainConfig.val_split {cfg.val_split!r} is the training split: name held-out scenes "
                         f"with val_scenes instead (validation must never see training images)")
    train_inst = collect_instances(dataset, cfg.split, cfg.obj_id, cfg.min_visib_fract, scenes=cfg.scenes,
                                   exclude_scenes=val_scenes if cfg.val_split in (None, cfg.split) else ())
    train_ds = CropDataset(train_inst, mesh, info, crop_settings(cfg, net, True), seed=cfg.seed)
    val_ds = None
    if cfg.val_split is not None or val_scenes:
        split = cfg.val_split or cfg.split
        val_inst = collect_instances(dataset, split, cfg.obj_id, cfg.min_visib_fract,
                                     scenes=sorted(val_scenes) if val_scenes else None)
        if len(val_inst) > cfg.val_max_instances:  # a fixed, evenly spread subset
            pick = np.linspace(0, len(val_inst) - 1, cfg.val_max_instances).round().astype(int)
            val_inst = [val_inst[i] for i in pick]
        val_ds = CropDataset(val_inst, mesh, info, crop_settings(cfg, net, False), seed=cfg.seed)
    return train_ds, val_ds
