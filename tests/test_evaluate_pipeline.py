"""hccepose eval on a synthetic split: GT poses score perfectly, a known offset gives the known errors, a
symmetric object rotated by its symmetry scores perfectly, GT masks give segmentation AP 1."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hccepose.bop import BopDataset, Detection, PoseResult, mask_to_rle, save_detections, save_results_csv
from hccepose.cli import main as cli_main
from hccepose.core.geometry import rotation_about_axis
from hccepose.evaluate.api import evaluate_results
from hccepose.evaluate.runner import targets_from_gt
from hccepose.synth import SynthConfig, generate_split


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("evalds") / "ds"
    generate_split(SynthConfig(out=root, objects=("drill", "can"), split="test", scenes=1, images_per_scene=3,
                               seed=3, width=200, height=150, supersample=1, distractors=1, progress=False))
    return root


def _gt_results(root, transform=None) -> list[PoseResult]:
    split = BopDataset(root).split("test")
    out = []
    for scene_id in split.scene_ids:
        scene = split.scene(scene_id)
        for im_id in scene.image_ids:
            for gt in scene.gt(im_id):
                R, t = (gt.R, gt.t) if transform is None else transform(gt)
                out.append(PoseResult(scene_id, im_id, gt.obj_id, 1.0, R, t, 0.5))
    return out


def test_gt_poses_score_one(dataset, tmp_path):
    csv = tmp_path / "m_ds-test.csv"
    save_results_csv(csv, _gt_results(dataset))
    scores = evaluate_results(dataset, "test", csv, progress=False)
    assert scores["targets"] > 0
    assert scores["bop19"] == pytest.approx({"AR": 1.0, "AR_VSD": 1.0, "AR_MSSD": 1.0, "AR_MSPD": 1.0})
    assert scores["add_s"]["recall_0.1d"] == 1.0 and scores["add_s"]["auc"] == pytest.approx(1.0)
    assert set(scores["per_object"]) == {"1", "2"}
    # by visibility: every GT instance in one bin, each non-empty bin perfect, visib_fract per estimate
    bins = scores["by_visibility"]
    assert sum(b["instances"] for b in bins.values()) == scores["targets"]
    assert all(b["bop19"]["AR"] == pytest.approx(1.0) for b in bins.values() if b["instances"])
    assert all(0.0 <= r["visib_fract"] <= 1.0 for r in scores["estimates"])


def test_known_translation_offset(dataset, tmp_path):
    # +12 mm along the camera's z axis: MSSD = 12 mm exactly, ADD = 12 mm
    csv = tmp_path / "m_ds-test.csv"
    save_results_csv(csv, _gt_results(dataset, lambda gt: (gt.R, gt.t + np.array([0.0, 0.0, 12.0]))))
    scores = evaluate_results(dataset, "test", csv, with_vsd=False, progress=False)
    diameters = {o: BopDataset(dataset).models_info[o].diameter for o in (1, 2)}
    for obj, block in scores["per_object"].items():
        theta = np.arange(0.05, 0.51, 0.05) * diameters[int(obj)]
        assert block["bop19"]["AR_MSSD"] == pytest.approx(np.mean(12.0 < theta))
    # ADD for the asymmetric drill is exactly the offset; ADD-S of the symmetric can is at most that
    assert scores["per_object"]["1"]["add_s"]["auc"] == pytest.approx(1.0 - 12.0 / 100.0)
    assert scores["per_object"]["2"]["add_s"]["auc"] >= 1.0 - 12.0 / 100.0
    assert all(r["mssd_mm"] == pytest.approx(12.0, abs=1e-6) for r in scores["estimates"])


def test_symmetric_object_rotated_by_its_symmetry_is_perfect(dataset, tmp_path):
    # the can (obj 2) is symmetric about z (continuous) and under a flip about x: use an off-grid angle + flip
    flip = rotation_about_axis([1.0, 0.0, 0.0], np.pi)
    sym = rotation_about_axis([0.0, 0.0, 1.0], 0.123) @ flip

    def rotate(gt):
        return (gt.R @ sym, gt.t) if gt.obj_id == 2 else (gt.R, gt.t)

    csv = tmp_path / "m_ds-test.csv"
    save_results_csv(csv, _gt_results(dataset, rotate))
    scores = evaluate_results(dataset, "test", csv, progress=False)
    can = scores["per_object"]["2"]
    # MSSD/MSPD sample the continuous symmetry every 2 pi / 315: an off-grid angle leaves < 1 mm
    assert can["bop19"]["AR_MSSD"] == 1.0 and can["bop19"]["AR_MSPD"] == 1.0
    assert can["bop19"]["AR_VSD"] == pytest.approx(1.0, abs=0.02)
    assert can["adi"]["recall_0.1d"] == 1.0


def test_segmentation_ap_and_cli(dataset, tmp_path):
    ds = BopDataset(dataset)
    split = ds.split("test")
    dets = []
    for t in targets_from_gt(ds, "test"):
        scene = split.scene(t.scene_id)
        for gt_id, (gt, info) in enumerate(zip(scene.gt(t.im_id), scene.gt_info(t.im_id))):
            if gt.obj_id == t.obj_id and info.px_count_visib > 0:
                dets.append(Detection(t.scene_id, t.im_id, gt.obj_id, 1.0, info.bbox_visib,
                                      mask_to_rle(scene.read_mask_visib(t.im_id, gt_id))))
    segm = tmp_path / "segm.json"
    save_detections(segm, dets)
    csv = tmp_path / "m_ds-test.csv"
    save_results_csv(csv, _gt_results(dataset))
    out = tmp_path / "scores.json"
    assert cli_main(["eval", "--dataset", str(dataset), "--split", "test", "--results", str(csv),
                     "--segmentation", str(segm), "--out", str(out)]) == 0
    scores = json.loads(out.read_text())
    assert scores["segm"]["AP"] == pytest.approx(1.0)
    assert scores["bop19"]["AR"] == pytest.approx(1.0)
    assert (tmp_path / "scores_estimates.jsonl").is_file()


def test_bad_results_file_names_the_file(dataset, tmp_path):
    bad = tmp_path / "m_ds-test.csv"
    bad.write_text("scene_id,im_id,obj_id,score,R,t,time\n0,0,1,1.0,1 0 0 0 1 0 0 0 1,0 0 500\n")
    with pytest.raises(ValueError, match="m_ds-test.csv"):
        evaluate_results(dataset, "test", bad, progress=False)


def test_cli_reports_bad_input_in_one_line(tmp_path, capsys):
    assert cli_main(["eval", "--dataset", str(tmp_path / "missing"), "--results", "x.csv"]) == 2
    err = capsys.readouterr().err
    assert "hccepose eval: error:" in err and "missing" in err and "Traceback" not in err
