"""The BOP 2024 6D detection score (evaluate.detection6d) on hand-made error tables, and end to end on the LM-O
layout fixture's test split with test_targets_bop24.json."""

from __future__ import annotations

import numpy as np
import pytest
from bop_layouts import shared_layout

from hccepose.bop import BopDataset, PoseResult
from hccepose.evaluate.detection6d import (
    ImageObjectErrors,
    average_precision,
    bop24_scores,
    compute_image_errors,
    keep_top_per_image,
)


def _item(scores, mssd, visib, obj_id=1, im_id=0, mspd=None, diameter=100.0):
    mssd = np.array(mssd, float).reshape(len(scores), len(visib))
    return ImageObjectErrors(0, im_id, obj_id, diameter, np.array(scores, float), mssd,
                             mssd if mspd is None else np.array(mspd, float), np.array(visib, float))


def test_average_precision_is_cocos_101_point_interpolation():
    # the toolkit's own example: TP pattern F T T F T F over 6 GTs
    tp = np.array([0, 1, 1, 0, 1, 0], float)
    c = np.cumsum(tp)
    recall, precision = c / 6, c / np.arange(1, 7)
    # max precision at recall >= r: 2/3 for r <= 2/6 (r = 0 .. 0.33: 34 points), 3/5 up to 3/6 (17), then 0
    assert average_precision(recall, precision) == pytest.approx((34 * 2 / 3 + 17 * 3 / 5) / 101)
    assert average_precision(np.array([1.0]), np.array([1.0])) == 1.0
    assert average_precision(np.zeros(0), np.zeros(0)) == 0.0


def test_one_image_two_instances_by_threshold():
    # estimate 0 (0.9) is 1 mm from GT 0; estimate 1 (0.8) is 30 mm from GT 1: matched from 0.35 x 100 mm on
    item = _item([0.9, 0.8], [[1, 80], [90, 30]], [0.5, 0.9])
    s = bop24_scores([item])
    low = 51 / 101  # TP then FP: recall 0.5 at precision 1
    assert s["mAP_MSSD"] == pytest.approx((6 * low + 4 * 1.0) / 10)
    # MSPD thresholds 5 ... 50 px on the same table: 30 < th from 35 px on
    assert s["mAP_MSPD"] == pytest.approx((6 * low + 4 * 1.0) / 10)
    assert s["bop24_mAP"] == pytest.approx(s["mAP_MSSD"]) and s["per_object"][1]["instances"] == 2


def test_hidden_instances_are_ignored():
    # GT 1 is 5 % visible: the estimate on it is neither a true nor a false positive, and it is no target
    both = _item([0.9, 0.8], [[50, 1], [1, 60]], [0.5, 0.05])
    assert bop24_scores([both])["mAP_MSSD"] == pytest.approx(1.0)
    only_hidden = _item([0.9], [[60, 1]], [0.5, 0.05])  # the visible one is missed
    assert bop24_scores([only_hidden])["mAP_MSSD"] == 0.0
    # a false positive (no GT within the threshold) counts
    fp = _item([0.9, 0.8], [[1, 99], [99, 99]], [0.5, 0.05])
    assert bop24_scores([fp])["mAP_MSSD"] == pytest.approx(1.0)  # the FP ranks below the TP: precision 1 at recall 1
    fp_first = _item([0.7, 0.8], [[1, 99], [99, 99]], [0.5, 0.05])
    assert bop24_scores([fp_first])["mAP_MSSD"] == pytest.approx(0.5)  # recall 1 only at precision 1/2


def test_objects_and_the_estimate_limit():
    # object 2 has GT in no image: its estimates are left out of the mean, as the toolkit does
    a = _item([0.9], [[1]], [1.0], obj_id=1)
    b = _item([0.95], np.zeros((1, 0)), [], obj_id=2)
    s = bop24_scores([a, b])
    assert sorted(s["per_object"]) == [1] and s["bop24_mAP"] == pytest.approx(1.0)
    # 100 false positives above the one true positive: the image's limit of 100 drops the true one
    many = _item(list(np.linspace(1.0, 0.5, 100)) + [0.1], [[99.0]] * 100 + [[1.0]], [1.0], obj_id=1)
    other = _item([0.05], [[1.0]], [1.0], obj_id=4)  # the same image's 102nd estimate
    kept = keep_top_per_image([many, other])
    assert len(kept[0].scores) == 100 and kept[0].scores.min() == 0.5 and len(kept[1].scores) == 0
    assert bop24_scores([many, other])["per_object"][1]["mAP_MSSD"] == 0.0
    # with room for all: recall 1 only at the 101st estimate, precision 1/101 there
    assert bop24_scores([many], max_per_image=101)["per_object"][1]["mAP_MSSD"] == pytest.approx(1 / 101)


def test_end_to_end_on_the_lmo_layout():
    root = shared_layout("lmo")
    ds = BopDataset(root)
    scene = ds.split("test").scene(2)
    gt_results = [PoseResult(2, im, g.obj_id, 1.0 - 0.1 * k, g.R, g.t, 0.5) for im in (0, 3)
                  for k, g in enumerate(scene.gt(im))]
    items = compute_image_errors(ds, "test", gt_results)
    assert {(it.im_id, it.obj_id) for it in items} == {(0, 1), (0, 5), (0, 12), (3, 1), (3, 5), (3, 12)}
    assert all(np.allclose(np.diag(it.mssd), 0) for it in items)
    s = bop24_scores(items)
    assert s["bop24_mAP"] == pytest.approx(1.0)  # the hidden instance of object 5 in image 3 is ignored
    # move every estimate of object 12 by 0.2 x its diameter along x: MSSD correct from 0.25 on (6 of 10), and
    # in pixels (fx = 640 at z ~ 900 mm) 0.2 x 50 mm -> ~7 px before the 640/width scale (= 1)
    d = ds.models_info[12].diameter
    shifted = [PoseResult(r.scene_id, r.im_id, r.obj_id, r.score, r.R, r.t + ([0.2 * d, 0, 0] if r.obj_id == 12
                                                                            else 0), r.time) for r in gt_results]
    s = bop24_scores(compute_image_errors(ds, "test", shifted))
    assert s["per_object"][12]["mAP_MSSD"] == pytest.approx(0.6)
    assert s["per_object"][1]["mAP_MSSD"] == s["per_object"][5]["mAP_MSSD"] == pytest.approx(1.0)
    assert s["mAP_MSSD"] == pytest.approx((1 + 1 + 0.6) / 3)
    with pytest.raises(ValueError, match="no 6D detection target image lies in split 'train_pbr'"):
        compute_image_errors(ds, "train_pbr", gt_results)


def test_evaluate_results_adds_the_bop24_block(tmp_path):
    from hccepose.bop import results_filename, save_results_csv
    from hccepose.evaluate.api import evaluate_results

    root = shared_layout("lmo")
    scene = BopDataset(root).split("test").scene(2)
    results = [PoseResult(2, im, g.obj_id, 1.0 - 0.1 * k, g.R, g.t + [1.0 * (g.obj_id == 12), 0, 0], 0.5)
               for im in (0, 3) for k, g in enumerate(scene.gt(im))]
    csv = tmp_path / results_filename("m", "lmo", "test")
    save_results_csv(csv, results)
    scores = evaluate_results(root, "test", csv, with_vsd=False, progress=False)  # the dataset's bop24 file
    assert scores["bop24"]["mAP_MSSD"] == pytest.approx(1.0) and scores["bop19"]["AR_MSSD"] == pytest.approx(1.0)
    # object 12 moved 1 mm: under 0.05 x its 53.9 mm diameter, and ~ 1 x 640 / 850 = 0.8 px in the image
    assert scores["per_object"][12]["bop24"] == {"mAP_MSSD": 1.0, "mAP_MSPD": 1.0, "instances": 2}
    assert scores["bop24"]["bop24_mAP"] == pytest.approx(1.0)
    given = evaluate_results(root, "test", csv, targets_json=root / "test_targets_bop24.json", with_vsd=False,
                             progress=False)
    assert given["bop24"] == scores["bop24"] and given["bop19"] == scores["bop19"]
    plain = evaluate_results(root, "test", csv, targets_json=root / "test_targets_bop19.json", with_vsd=False,
                             progress=False)
    assert "bop24" not in plain
