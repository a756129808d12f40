"""Training data: instances, crops (DZI), targets (codes <-> rendered xyz), augmentation, determinism, skips,
the resumable sampler, and the training config files."""

from __future__ import annotations

import logging
import shutil

import cv2
import numpy as np
import pytest
import torch
from tiny import TINY_OBJ_ID, tiny_dataset
from torch.utils.data import DataLoader

from hccepose.bop import BopDataset, read_rgb
from hccepose.bop.models_dir import load_models_dir
from hccepose.config import ConfigError, load_config, save_config
from hccepose.core import codec
from hccepose.core.geometry import square_crop
from hccepose.data import CropDataset, CropSettings, StepSampler, collect_instances, dzi_crop, warp_image
from hccepose.data.augment import augment, blur_settings, build_augmentation, seed_ops
from hccepose.model import IMAGENET_MEAN, IMAGENET_STD
from hccepose.train.config import TrainConfig

SETTINGS = CropSettings(input_size=64, output_size=32)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tiny_dataset(tmp_path_factory.mktemp("tiny_data") / "ds", {"train_pbr": 2}, images_per_scene=3)
    ds = BopDataset(root)
    meshes, infos = load_models_dir(ds.models_dir)
    inst = collect_instances(ds, "train_pbr", TINY_OBJ_ID, min_visib_fract=0.2)
    return root, ds, meshes[TINY_OBJ_ID], infos[TINY_OBJ_ID], inst


def _dataset(tiny, **changes) -> CropDataset:
    _, _, mesh, info, inst = tiny
    settings = CropSettings(**{**SETTINGS.__dict__, **changes})
    return CropDataset(inst, mesh, info, settings, seed=3)


def test_instances_filter_by_visible_fraction(tiny):
    _, ds, _, _, inst = tiny
    split = ds.split("train_pbr")
    expected = [(s, im, g) for s in split.scene_ids for im in split.scene(s).image_ids
                for g, (gt, gi) in enumerate(zip(split.scene(s).gt(im), split.scene(s).gt_info(im)))
                if gt.obj_id == TINY_OBJ_ID and gi.visib_fract >= 0.2]
    assert [(i.scene_id, i.im_id, i.gt_id) for i in inst] == expected
    assert len(inst) >= 4
    only0 = collect_instances(ds, "train_pbr", TINY_OBJ_ID, exclude_scenes=[1])
    assert {i.scene_id for i in only0} == {0}
    with pytest.raises(ValueError, match="object 99"):
        collect_instances(ds, "train_pbr", 99)


def test_sample_shapes_codes_and_masks(tiny):
    d = _dataset(tiny)
    s = d[(0, 1)]
    c = codec.code_channels("hcce", 8)
    assert s["image"].shape == (3, 64, 64) and s["image"].dtype == torch.float32
    assert s["mask"].shape == (32, 32) and s["label_mask"].shape == (32, 32)
    for k in ("front_codes", "back_codes"):
        assert s[k].shape == (c, 32, 32)
    for k in ("front_xyz", "back_xyz"):
        assert s[k].shape == (3, 32, 32)
    sil = s["label_mask"].numpy() > 0
    vis = s["mask"].numpy() > 0
    assert vis.sum() > 50 and not (vis & ~sil).any()  # visible mask within the rendered silhouette
    for surface in ("front", "back"):
        codes = s[f"{surface}_codes"].permute(1, 2, 0).double().numpy()
        xyz = s[f"{surface}_xyz"].permute(1, 2, 0).double().numpy()
        assert np.abs(codec.decode(codes, "hcce", 8)[sil] - xyz[sil]).max() < 1e-5  # codes decode to the labels
        assert xyz[sil].min() >= -1e-6 and xyz[sil].max() <= 1 + 1e-6 and np.all(codes[~sil] == 0)
    # the back surface is behind the front one: its denormalised coordinates differ on most pixels
    f = codec.denormalise(s["front_xyz"].permute(1, 2, 0).double().numpy(), d.info)[sil]
    b = codec.denormalise(s["back_xyz"].permute(1, 2, 0).double().numpy(), d.info)[sil]
    assert np.mean(np.linalg.norm(f - b, axis=1) > 5.0) > 0.8
    inst = d.instances[1]
    m = s["meta"]
    assert (int(m["scene_id"]), int(m["im_id"]), int(m["gt_id"])) == (inst.scene_id, inst.im_id, inst.gt_id)
    assert torch.equal(m["K"], torch.from_numpy(inst.K)) and torch.equal(m["t"], torch.from_numpy(inst.t))


def test_rgb_crop_and_labels_share_the_crop(tiny):
    """DZI off, no augmentation: the image is exactly the warped RGB, the crop is geometry.square_crop, and the
    rendered silhouette agrees with the dataset's mask_visib (an unoccluded object)."""
    d = _dataset(tiny, dzi=False, augment=False)
    for i in range(len(d)):
        s, inst = d[i], d.instances[i]
        crop = square_crop(inst.bbox_visib, 1.5)
        assert np.allclose(s["meta"]["crop"].numpy(), [crop.cx, crop.cy, crop.side])
        expected = warp_image(read_rgb(inst.rgb_path), crop, 64)
        mean, std = np.array(IMAGENET_MEAN), np.array(IMAGENET_STD)
        back = (s["image"].permute(1, 2, 0).numpy() * std + mean) * 255.0
        assert np.abs(back - expected).max() < 0.01
        sil, vis = s["label_mask"].numpy() > 0, s["mask"].numpy() > 0
        assert vis.sum() / sil.sum() > 0.85  # mostly visible: labels and the image's mask line up


def test_dzi_jitter_ranges():
    rng = np.random.default_rng(0)
    box = (100, 50, 40, 20)
    base = square_crop(box)
    crops = [dzi_crop(box, rng) for _ in range(500)]
    dx = np.array([c.cx - base.cx for c in crops]) / 40
    dy = np.array([c.cy - base.cy for c in crops]) / 20
    sc = np.array([c.side / base.side for c in crops])
    assert np.abs(dx).max() <= 0.25 and np.abs(dy).max() <= 0.25 and dx.std() > 0.1
    assert sc.min() >= 0.75 and sc.max() <= 1.25 and sc.std() > 0.1
    assert dzi_crop(box, None) == base


def test_deterministic_per_seed_epoch_index(tiny):
    a, b = _dataset(tiny), _dataset(tiny)
    s1, s2 = a[(2, 1)], b[(2, 1)]
    for k in ("image", "mask", "front_codes", "back_codes"):
        assert torch.equal(s1[k], s2[k])
    assert not torch.equal(s1["image"], a[(3, 1)]["image"])  # another epoch: another jitter / augmentation
    # independent of the worker that makes it (and forked workers survive a parent whose OpenCV thread pool
    # is running: a large warp starts it)
    cv2.warpAffine(np.zeros((1500, 1500, 3), np.uint8), np.eye(2, 3), (1500, 1500))
    keys = [(0, 0), (0, 1), (1, 2), (1, 0)]
    serial = [a[k]["image"] for k in keys]
    loader = DataLoader(a, batch_size=2, sampler=keys, num_workers=2)
    batched = torch.cat([batch["image"] for batch in loader])
    assert torch.equal(torch.stack(serial), batched)


def test_image_cache_gives_the_same_samples_and_reads_each_file_once(tiny, monkeypatch):
    import hccepose.data.dataset as dataset_module

    plain, cached = _dataset(tiny), _dataset(tiny, cache_images=True)
    reads = []
    real_read_rgb = dataset_module.read_rgb
    monkeypatch.setattr(dataset_module, "read_rgb", lambda path: reads.append(path) or real_read_rgb(path))
    keys = [(e, i) for e in range(3) for i in range(len(plain))]
    for key in keys:
        a, b = plain[key], cached[key]
        for k in ("image", "mask", "label_mask", "front_codes", "back_codes"):
            assert torch.equal(a[k], b[k]), (key, k)
    images = {inst.rgb_path for inst in plain.instances}
    assert len(reads) == len(keys) + len(images)  # plain: every sample; cached: each image once
    assert set(cached._rgb_cache) == images


def test_augmentation_is_seeded_and_keeps_format():
    chain = build_augmentation(p=1.0)
    img = np.random.default_rng(1).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    outs = [augment(chain, img, np.random.default_rng(s)) for s in (7, 7, 8)]
    assert np.array_equal(outs[0], outs[1]) and not np.array_equal(outs[0], outs[2])
    assert outs[0].dtype == np.uint8 and outs[0].shape == img.shape
    changed = np.mean([not np.array_equal(augment(chain, img, np.random.default_rng(s)), img) for s in range(20)])
    assert changed > 0.8
    # the chain's own probability: with p = 0.5 about half the images come back untouched
    half = build_augmentation(p=0.5)
    changed = np.mean([not np.array_equal(augment(half, img, np.random.default_rng(s)), img) for s in range(200)])
    assert abs(changed - 0.5) < 0.1


def test_blur_scales_with_the_crop_size(tiny):
    # the paper's settings are pixels of a 256-px crop: sigma 0.1-3, motion kernel 3-7
    assert blur_settings(256) == ((3, 7), (0.1, 3.0))
    (k64, sigma64), (k512, sigma512) = blur_settings(64), blur_settings(512)
    assert k64 == (3, 3) and sigma64 == pytest.approx((0.025, 0.75))
    assert k512 == (5, 13) and sigma512 == pytest.approx((0.2, 6.0))
    with pytest.raises(ValueError, match="input_size"):
        blur_settings(0)
    # the dataset builds its chain for its own input size
    root, *_ = tiny
    ds = BopDataset(root)
    meshes, infos = load_models_dir(ds.models_dir)
    d = CropDataset(collect_instances(ds, "train_pbr", TINY_OBJ_ID), meshes[TINY_OBJ_ID], infos[TINY_OBJ_ID],
                    CropSettings(input_size=64, output_size=32, levels=4), seed=0)
    blur = next(op for op in d._chain.transforms if type(op).__name__ == "GaussianBlur")
    assert tuple(blur.sigma_limit) == pytest.approx((0.025, 0.75))
    # the same 64-px edge: the 64-px chain's blur spreads it over fewer columns than the 256-px settings do
    img = np.zeros((64, 64, 3), np.uint8)
    img[:, 32:] = 255

    def mean_edge_width(input_size: int) -> float:
        op = next(op for op in build_augmentation(1.0, input_size).transforms if type(op).__name__ == "GaussianBlur")
        op.p = 1.0
        widths = []
        for seed in range(20):
            op.set_random_seed(seed)
            row = op(image=img)["image"][0, :, 0]
            widths.append(np.count_nonzero((row > 0) & (row < 255)))
        return float(np.mean(widths))

    assert mean_edge_width(64) < 0.5 * mean_edge_width(256)


def test_unreadable_image_is_a_logged_skip(tiny, tmp_path, caplog):
    root = tiny[0]
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    ds = BopDataset(copy)
    meshes, infos = load_models_dir(ds.models_dir)
    inst = collect_instances(ds, "train_pbr", TINY_OBJ_ID)
    with open(inst[0].rgb_path, "wb") as f:
        f.write(b"not an image")
    d = CropDataset(inst, meshes[TINY_OBJ_ID], infos[TINY_OBJ_ID], SETTINGS, seed=0)
    with caplog.at_level(logging.WARNING, logger="hccepose.data.dataset"):
        s = d[0]
    assert int(s["meta"]["index"]) == 1 and d.skipped == 1
    assert any("skipping instance 0" in r.getMessage() for r in caplog.records)


def test_step_sampler_resumes_and_splits_ranks():
    full = list(StepSampler(10, 3, seed=5, total_steps=8))
    tail = list(StepSampler(10, 3, seed=5, start_step=4, total_steps=8))
    assert tail == full[12:]
    epochs = {}
    for e, i in full[:20]:
        epochs.setdefault(e, []).append(i)
    assert sorted(epochs[0]) == list(range(10)) and sorted(epochs[1]) == list(range(10))
    assert epochs[0] != epochs[1]
    r0 = StepSampler(10, 3, seed=5, rank=0, world_size=2).step_keys(1)
    r1 = StepSampler(10, 3, seed=5, rank=1, world_size=2).step_keys(1)
    assert not set(r0) & set(r1) and r0 + r1 == full[6:12]


def test_train_config_files_round_trip(tmp_path):
    cfg = TrainConfig.from_dict({"dataset": "/data/x", "obj_id": 3, "preset": "small", "input_size": 64,
                                 "overrides": {"decoder_channels": 16}, "val_scenes": [4, 5],
                                 "dzi_scale": (0.8, 1.2), "minutes": 2.5})
    for name in ("c.yaml", "c.toml", "c.json"):
        path = save_config(cfg, tmp_path / name)
        assert load_config(path, TrainConfig) == cfg
    (tmp_path / "bad.yaml").write_text("obj_id: 1\nbatch_sise: 4\n")
    with pytest.raises(ConfigError, match="batch_sise"):
        load_config(tmp_path / "bad.yaml", TrainConfig)
    (tmp_path / "bad2.toml").write_text('lr = "fast"\n')
    with pytest.raises(ConfigError, match="lr"):
        load_config(tmp_path / "bad2.toml", TrainConfig)
    with pytest.raises(ConfigError, match="batch_size"):
        TrainConfig.from_dict({"batch_size": 0})


def test_augmentation_ops_fire_independently():
    chain = build_augmentation(p=1.0)
    chain.save_applied_params = True
    img = np.random.default_rng(1).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    counts: dict[str, int] = {}
    n = 200
    for s in range(n):
        seed_ops(chain, np.random.default_rng(s))  # what augment() does before applying the chain
        for name in {t[0] for t in chain(image=img)["applied_transforms"]}:
            counts[name] = counts.get(name, 0) + 1
    # each op at its own probability (REFERENCE_FACTS): salt-and-pepper 0.3, motion blur 0.2, dropout 0.4, ...
    assert abs(counts["SaltAndPepper"] / n - 0.3) < 0.1
    assert abs(counts["MotionBlur"] / n - 0.2) < 0.1
    assert abs(counts["CoarseDropout"] / n - 0.4) < 0.1
    assert abs(counts["InvertImg"] / n - 0.4) < 0.1


def test_crop_settings_defaults_are_the_train_configs():
    """CropSettings owns plain defaults (data does not import the config); they are TrainConfig's."""
    from hccepose.train.config import TrainConfig

    data, cfg = CropSettings(), TrainConfig()
    for name in ("crop_scale", "dzi", "dzi_shift", "dzi_scale", "augment", "augment_p", "cache_images"):
        assert getattr(data, name) == getattr(cfg.data, name), name
