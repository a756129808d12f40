"""The Estimator end to end with a stand-in network that outputs the exact codes of the GT pose: the chain
crop -> network -> decode -> PnP must recover the pose (pixel conventions, crop mapping, codec, PnP)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stand_in import R_GT, T_GT, FixedLogits, K
from stand_in import logit as _logit

from hccepose.core import codec
from hccepose.core.geometry import crop_affine, crop_pixel_grid, square_crop
from hccepose.detect.boxes import BoxDetection
from hccepose.inference.estimator import Estimator, ObjectNetwork, crop_mask_to_image
from hccepose.render import render_labels
from hccepose.synth.objects import builtin_object


def _exact_network(mesh, info, box, out_size=64, levels=8):
    crop = square_crop(box, 1.5)
    labels = render_labels(mesh, info, K, R_GT, T_GT, crop, out_size)
    front = codec.encode(codec.normalise(labels.front_xyz, info), "hcce", levels)
    back = codec.encode(codec.normalise(labels.back_xyz, info), "hcce", levels)
    mask_logit = np.where(labels.mask, 12.0, -12.0)[..., None]
    logits = np.concatenate([mask_logit, _logit(front), _logit(back)], axis=-1)
    tensor = torch.from_numpy(np.moveaxis(logits, -1, 0)[None].astype(np.float32))
    return ObjectNetwork(obj_id=1, model=FixedLogits(tensor), info=info, scheme="hcce", levels=levels,
                         input_size=2 * out_size, output_size=out_size), labels


def _box(mesh):
    uvw = (mesh.vertices @ R_GT.T + T_GT) @ K.T
    uv = uvw[:, :2] / uvw[:, 2:]
    lo, hi = np.floor(uv.min(0)), np.ceil(uv.max(0))
    return [lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]]


@pytest.mark.parametrize("refine_error", ["object", "image"])
def test_exact_codes_recover_the_pose(refine_error):
    mesh, info = builtin_object("drill")
    box = _box(mesh)
    net, labels = _exact_network(mesh, info, box)
    est = Estimator([net], seed=0, refine_error=refine_error)
    image = np.zeros((240, 320, 3), np.uint8)
    out = est.estimate(image, K, [BoxDetection(1, tuple(box), 0.9), BoxDetection(7, tuple(box), 0.5)])
    assert len(out) == 1  # object 7 has no network: ignored
    e = out[0]
    assert e.success, e.reason
    angle = np.degrees(np.arccos(np.clip((np.trace(e.R.T @ R_GT) - 1) / 2, -1, 1)))
    assert angle < 0.1
    assert np.linalg.norm(e.t - T_GT) < 1.0
    assert 0.9 * 0.9 < e.score <= 0.9  # detection score x inlier ratio (exact codes: nearly all inliers)
    assert set(e.timings_ms) == {"crop", "network", "decode", "pnp"}
    # decoded coordinates equal the rendered labels to the 8-level resolution of the codec
    err = np.abs(e.front_xyz[labels.mask] - labels.front_xyz[labels.mask])
    assert np.all(err <= info.size_xyz / 2**8 + 1e-4)
    # the image-resolution mask covers the object's projected centre
    u, v = (K @ T_GT)[:2] / T_GT[2]
    assert e.mask[int(round(v)), int(round(u))]


def test_mask_threshold_picks_the_pixels_used():
    mesh, info = builtin_object("drill")
    box = _box(mesh)
    net, labels = _exact_network(mesh, info, box)
    # inside the silhouette: probability 0.8 on the left half of the crop, 0.95 on the right half
    unsure = np.zeros_like(labels.mask)
    unsure[:, : labels.mask.shape[1] // 2] = True
    mask_logit = np.where(labels.mask, np.where(unsure, _logit(np.array(0.8)), _logit(np.array(0.95))), -12.0)
    net.model.logits[0, 0] = torch.from_numpy(mask_logit.astype(np.float32))
    image = np.zeros((240, 320, 3), np.uint8)
    for threshold, expected in ((0.5, labels.mask), (0.9, labels.mask & ~unsure)):
        e = Estimator([net], seed=0, mask_threshold=threshold).estimate(image, K, [BoxDetection(1, tuple(box), 1.0)])[0]
        assert np.array_equal(e.crop_mask, expected)
        assert e.success and np.linalg.norm(e.t - T_GT) < 1.0  # the exact codes of the half still give the pose
    with pytest.raises(ValueError, match="mask_threshold"):
        Estimator([net], mask_threshold=1.0)


def test_decode_levels_skip_the_noisy_fine_levels():
    """Codes exact at levels 1-3 and noise at 4-8: decoding 3 levels gives the labels back, all 8 do not."""
    mesh, info = builtin_object("drill")
    box = _box(mesh)
    net, labels = _exact_network(mesh, info, box)
    logits = net.model.logits.clone()
    rng = torch.Generator().manual_seed(0)
    for surface in range(2):
        for axis in range(3):
            first = 1 + surface * 24 + axis * 8
            logits[0, first + 3:first + 8] = torch.randn(logits[0, first + 3:first + 8].shape, generator=rng) * 3
    net.model.logits.copy_(logits)
    image = np.zeros((240, 320, 3), np.uint8)
    m = labels.mask
    errors = {}
    for use in (None, 3):
        net.decode_levels = use
        e = Estimator([net], seed=0).estimate(image, K, [BoxDetection(1, tuple(box), 1.0)])[0]
        errors[use] = np.abs(e.front_xyz[m] - labels.front_xyz[m]).max(axis=-1)
        if use == 3:
            angle = np.degrees(np.arccos(np.clip((np.trace(e.R.T @ R_GT) - 1) / 2, -1, 1)))
            assert e.success and angle < 0.1 and np.linalg.norm(e.t - T_GT) < 1.0
    assert errors[3].max() < 1e-3  # level 3's continuous code places every point exactly
    assert np.median(errors[None]) > info.size_xyz.min() / 2**6  # the noise scatters the 8-level decode


def test_inlier_threshold_is_the_papers_2px_unless_output_pixels_are_wider():
    from hccepose.core.geometry import CropBox

    est = Estimator([])
    assert est.inlier_threshold(CropBox(100.0, 100.0, 150.0), 128) == 2.0  # 1.17 px per output pixel
    assert est.inlier_threshold(CropBox(100.0, 100.0, 224.0), 32) == pytest.approx(1.5 * 7.0)
    assert Estimator([], threshold_px=3.0, threshold_output_px=1e-3).inlier_threshold(CropBox(0, 0, 999.0), 8) == 3.0


def test_crop_mask_round_trip():
    crop = square_crop([100, 60, 40, 30], 1.5)
    n = 32
    m = np.zeros((n, n), bool)
    m[5, 20] = True
    image_mask = crop_mask_to_image(m, crop, (240, 320))
    grid = crop_pixel_grid(crop, n)
    # crop pixel (row 5, col 20) covers side/n = 1.875 image pixels around its centre grid[5, 20]
    ys, xs = np.nonzero(image_mask)
    assert np.all(np.abs(xs - grid[5, 20, 0]) <= crop.side / n / 2 + 0.5)
    assert np.all(np.abs(ys - grid[5, 20, 1]) <= crop.side / n / 2 + 0.5)
    assert len(xs) >= 1
    # and back: every marked image pixel maps into crop pixel (5, 20)
    A = crop_affine(crop, n)
    k = np.rint(A[:2, :2] @ np.stack([xs, ys]) + A[:2, 2:])
    assert np.all(k[0] == 20) and np.all(k[1] == 5)


def test_bad_image_is_a_clear_error():
    mesh, info = builtin_object("drill")
    net, _ = _exact_network(mesh, info, _box(mesh))
    with pytest.raises(ValueError, match="RGB uint8"):
        Estimator([net]).estimate(np.zeros((10, 10, 4), np.uint8), K, [])


class BoxesDetector:
    """A stand-in detector: the same boxes for every image (``.detect``), for objects ``obj_ids``."""

    def __init__(self, boxes: list[BoxDetection], obj_ids: tuple[int, ...]):
        self.boxes, self.obj_ids, self.name, self.calls = boxes, obj_ids, "detector:stand-in", 0

    def detect(self, image: np.ndarray) -> list[BoxDetection]:
        self.calls += 1
        return sorted(self.boxes, key=lambda d: -d.score)


def test_settings_object_and_keyword_overrides():
    from hccepose.config import ConfigError
    from hccepose.inference.settings import InferenceSettings
    from hccepose.pnp import PnPSettings
    from hccepose.rgbd import RGBDSettings

    est = Estimator([], settings=InferenceSettings(pnp=PnPSettings(strategy="f", iterations=30)), seed=4)
    p = est.settings.pnp
    assert (p.strategy, p.iterations, p.seed, p.refine_error) == ("f", 30, 4, "object")
    assert Estimator([], strategy="b").settings == InferenceSettings(pnp=PnPSettings(strategy="b"))  # leaf keywords
    assert Estimator([], rgbd=RGBDSettings(icp_rounds=3)).settings.rgbd.icp_rounds == 3  # or a whole section
    assert Estimator([], depth_iterations=7).settings.rgbd.depth_iterations == 7
    for bad, word in (({"iterations": 0}, "iterations"), ({"threshold_px": -1.0}, "threshold_px"),
                      ({"strategy": "x"}, "strategy"), ({"nosuch": 1}, "nosuch"), ({"icp_points": 0}, "icp_points")):
        with pytest.raises(ConfigError, match=word):
            Estimator([], **bad)


def test_estimate_without_boxes_uses_the_detector():
    mesh, info = builtin_object("drill")
    box = tuple(_box(mesh))
    net, _ = _exact_network(mesh, info, box)
    image = np.zeros((240, 320, 3), np.uint8)
    with pytest.raises(ValueError, match="no detector"):
        Estimator([net]).estimate(image, K)
    detector = BoxesDetector([BoxDetection(1, box, 0.9, "detector:stand-in"),
                              BoxDetection(5, box, 0.8, "detector:stand-in")], (1, 5))
    est = Estimator([net], seed=0, detector=detector)
    out = est.estimate(image, K)
    assert len(out) == 1 and out[0].obj_id == 1 and out[0].success  # object 5 has no network: dropped
    assert out[0].detection.source == "detector:stand-in" and detector.calls == 1
    assert np.linalg.norm(out[0].t - T_GT) < 1.0
    assert est.estimate(image, K, []) == [] and detector.calls == 1  # given boxes (none) win over the detector
    with pytest.raises(ValueError, match=r"objects \[3, 4\].*objects \[1\]"):
        Estimator([net], detector=BoxesDetector([], (3, 4)))


def test_settings_load_from_a_flat_mapping_and_are_read_through_their_sections():
    """The flat mapping of run.json and of the ablation's variants (leaf names) loads into the sections and comes
    back out the same; the Estimator has no attribute per setting (its settings are read where they live)."""
    from hccepose.config import ConfigError
    from hccepose.inference.settings import InferenceSettings
    from hccepose.pnp import PnPSettings

    flat = {"strategy": "bf", "seed": 7, "mask_threshold": 0.6, "depth_iterations": 5}
    s = InferenceSettings.from_dict(flat)
    assert (s.pnp.strategy, s.pnp.seed, s.mask_threshold, s.rgbd.depth_iterations, s.pnp.iterations) == \
        ("bf", 7, 0.6, 5, 150)
    assert InferenceSettings.from_dict(s.to_flat()) == s == InferenceSettings.from_dict(
        {"pnp": {"strategy": "bf", "seed": 7}, "rgbd": {"depth_iterations": 5}, "mask_threshold": 0.6})
    leaves = list(InferenceSettings().to_flat())
    assert len(leaves) == len(set(leaves)) and {"strategy", "min_confidence", "depth_min_confidence"} <= set(leaves)
    with pytest.raises(ConfigError, match="nosuch"):
        InferenceSettings.from_dict({"nosuch": 1})
    est = Estimator([], settings=s)
    assert est.settings.pnp == PnPSettings(strategy="bf", seed=7)
    with pytest.raises(AttributeError):
        est.strategy  # noqa: B018


def test_output_cache_skips_the_network_for_crops_it_has_seen():
    """With an OutputCache, the second estimate of the same crops does not run the network and gives the same
    arrays (a setting after the network may differ: the ablation's inference variants)."""
    from hccepose.inference.cache import OutputCache

    mesh, info = builtin_object("drill")
    box = _box(mesh)
    net, _ = _exact_network(mesh, info, box)
    calls = []
    net.model.register_forward_hook(lambda *_: calls.append(1))
    cache = OutputCache(10**8)
    image = np.zeros((240, 320, 3), np.uint8)
    det = [BoxDetection(1, tuple(box), 0.9)]
    first = Estimator([net], seed=0, output_cache=cache).estimate(image, K, det)[0]
    assert len(calls) == 1 and len(cache) == 1
    again = Estimator([net], seed=0, output_cache=cache).estimate(image, K, det)[0]
    assert len(calls) == 1 and cache.hits == 1
    for name in ("crop_mask", "front_xyz", "back_xyz", "codes", "R", "t"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    other = Estimator([net], seed=0, output_cache=cache, strategy="f").estimate(image, K, det)[0]
    assert len(calls) == 1 and other.success
    Estimator([net], seed=0, output_cache=OutputCache(0)).estimate(image, K, det)  # too small to keep anything
    assert len(calls) == 2
    with pytest.raises(ValueError, match="max_bytes"):
        OutputCache(-1)
