"""The report's samples draw an estimate and the GT instance eval matched it to: two instances of one object in
one image, each estimate a known offset from one of them, one of the two low-confidence; swapped pairs fail."""

from __future__ import annotations

import numpy as np
import pytest

from hccepose.bop import BopDataset, PoseResult
from hccepose.evaluate.runner import compute_target_errors, per_estimate_records, targets_from_gt
from hccepose.report.samples import Models, _sample_caption, group_estimates, join_estimate, sample_poses
from hccepose.synth import SynthConfig, generate_split
from tests.tiny import TINY_OBJ_ID, coloured_box


@pytest.fixture(scope="module")
def two_instances(tmp_path_factory):
    from hccepose.bop.models_dir import save_models_dir

    root = tmp_path_factory.mktemp("pair") / "ds"
    save_models_dir(root / "models", {TINY_OBJ_ID: coloured_box()})
    generate_split(SynthConfig(out=root, split="test", scenes=1, images_per_scene=3, seed=5, models_dir=root / "models",
                               width=160, height=120, targets_per_scene=(2, 2), distractors=0, supersample=1,
                               progress=False))
    split = BopDataset(root).split("test")
    scene = split.scene(split.scene_ids[0])
    for im_id in scene.image_ids:
        if sum(i.visib_fract >= 0.1 for i in scene.gt_info(im_id)) == 2 and len(scene.gt(im_id)) == 2:
            return root, scene.scene_id, im_id
    pytest.skip("no image with both instances visible")


def test_samples_pair_each_estimate_with_its_own_instance(two_instances):
    root, scene_id, im_id = two_instances
    ds = BopDataset(root)
    gts = ds.split("test").scene(scene_id).gt(im_id)
    offsets = (3.0, 7.0)  # mm along z: estimate k is GT k moved by offsets[k]
    scores = (0.4, 0.9)  # the estimate of GT 0 ranks second
    results = [PoseResult(scene_id, im_id, TINY_OBJ_ID, s, g.R, g.t + np.array([0.0, 0.0, d]), 0.1)
               for g, d, s in zip(gts, offsets, scores)]
    targets = [t for t in targets_from_gt(ds, "test") if (t.scene_id, t.im_id) == (scene_id, im_id)]
    records = per_estimate_records(compute_target_errors(ds, "test", results, targets, with_vsd=False,
                                                         progress=False))
    assert sorted(r["gt_id"] for r in records) == [0, 1]
    for r in records:
        k = r["gt_id"]
        assert r["mssd_mm"] == pytest.approx(offsets[k], abs=1e-6) and r["score"] == pytest.approx(scores[k])
    # estimates.jsonl: the estimate of GT 0 is low-confidence (success false), listed first
    lines = [{"scene_id": scene_id, "im_id": im_id, "obj_id": TINY_OBJ_ID, "score": res.score,
              "success": k == 1, "low_confidence": k == 0, "R": res.R.reshape(-1).tolist(),
              "t": res.t.tolist(), "confidence": 0.1 if k == 0 else 0.8} for k, res in enumerate(results)]
    groups = group_estimates(lines)
    models = Models(root, "test")
    for r in records:
        k = r["gt_id"]
        line = join_estimate(r, groups)
        assert line is lines[k]  # the low-confidence line is found, not "no matching line"
        (R, t), (R_gt, t_gt) = sample_poses(r, line, models)
        np.testing.assert_allclose(t - t_gt, [0.0, 0.0, offsets[k]], atol=1e-6)  # swapped: ~ instance distance
        np.testing.assert_allclose(t_gt, gts[k].t)
        caption = _sample_caption("best", 0, r, line)
        assert ("low confidence" in caption) == (k == 0)
        assert f"GT instance {k}" in caption
