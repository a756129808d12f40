"""What a run is made of, from its TrainConfig: the network config, the object's mesh and ModelInfo, and the
training / validation crop datasets."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from hccepose.bop import BopDataset
from hccepose.bop.models_dir import load_models_dir
from hccepose.core.model_info import ModelInfo
from hccepose.data import CropDataset, CropSettings, collect_instances
from hccepose.mesh import Mesh
from hccepose.model import NetworkConfig
from hccepose.model.network import PRESETS
from hccepose.train.config import TrainConfig


def network_config(cfg: TrainConfig) -> NetworkConfig:
    """The preset's NetworkConfig with cfg.network's sizes / levels / scheme / pretrained / overrides applied."""
    net = cfg.network
    changes: dict[str, Any] = {k: getattr(net, k) for k in ("input_size", "output_size", "levels", "scheme",
                                                             "pretrained") if getattr(net, k) is not None}
    if cfg.network.input_size is not None and cfg.network.output_size is None:
        changes["output_size"] = cfg.network.input_size // 2
    names = {f.name for f in dataclasses.fields(NetworkConfig)}
    bad = sorted(set(cfg.network.overrides) - names)
    if bad:
        raise ValueError(f"TrainConfig.network: unknown NetworkConfig field(s) {bad}; known: {sorted(names)}")
    changes.update(cfg.network.overrides)
    return dataclasses.replace(PRESETS[cfg.network.preset], **changes)


def crop_settings(cfg: TrainConfig, net: NetworkConfig, train: bool) -> CropSettings:
    """The crops of ``net`` with cfg's data settings: DZI, augmentation and the image cache only for training."""
    data = cfg.data
    return CropSettings(input_size=net.input_size, output_size=net.output_size, scheme=net.scheme, levels=net.levels,
                        crop_scale=data.crop_scale, dzi=data.dzi and train, dzi_shift=data.dzi_shift,
                        dzi_scale=tuple(data.dzi_scale), augment=data.augment and train, augment_p=data.augment_p,
                        cache_images=data.cache_images and train)


def load_object(dataset: BopDataset, obj_id: int) -> tuple[Mesh, ModelInfo]:
    """The mesh and ModelInfo of obj_id from the dataset's models/ folder (ValueError naming the folder)."""
    meshes, infos = load_models_dir(dataset.models_dir)
    if obj_id not in meshes or obj_id not in infos:
        raise ValueError(f"{dataset.models_dir}: no model for obj_id {obj_id} (found {sorted(meshes)})")
    return meshes[obj_id], infos[obj_id]


def build_datasets(cfg: TrainConfig, net: NetworkConfig, mesh: Mesh, info: ModelInfo,
                   dataset: BopDataset) -> tuple[CropDataset, CropDataset | None]:
    """Training crops (DZI + augmentation) and validation crops (neither; None when no validation set)."""
    data, val = cfg.data, cfg.validation
    val_scenes = set(val.val_scenes)
    if data.scenes is not None and val_scenes & set(data.scenes):
        raise ValueError(f"TrainConfig: validation scenes {sorted(val_scenes & set(data.scenes))} are also "
                         f"training scenes")
    if val.val_split is not None and val.val_split == data.split and not val_scenes:
        raise ValueError(f"TrainConfig.val_split {val.val_split!r} is the training split: name held-out scenes "
                         f"with val_scenes instead (validation must never see training images)")
    train_inst = collect_instances(dataset, data.split, data.obj_id, data.min_visib_fract, scenes=data.scenes,
                                   exclude_scenes=val_scenes if val.val_split in (None, data.split) else ())
    train_ds = CropDataset(train_inst, mesh, info, crop_settings(cfg, net, True), seed=cfg.run.seed)
    val_ds = None
    if val.val_split is not None or val_scenes:
        split = val.val_split or data.split
        val_inst = collect_instances(dataset, split, data.obj_id, data.min_visib_fract,
                                     scenes=sorted(val_scenes) if val_scenes else None)
        if len(val_inst) > val.val_max_instances:  # a fixed, evenly spread subset
            pick = np.linspace(0, len(val_inst) - 1, val.val_max_instances).round().astype(int)
            val_inst = [val_inst[i] for i in pick]
        val_ds = CropDataset(val_inst, mesh, info, crop_settings(cfg, net, False), seed=cfg.run.seed)
    return train_ds, val_ds
