"""``hccepose score`` on a tiny dataset: the detector's, the oracle's and the RGB-D scores in one scores.json
(the detector's BOP 2D AP among them, equal to ``detector eval`` on the same detections) and one report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from tiny import tiny_dataset

from hccepose.cli import main


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("score")
    ds = tiny_dataset(root / "ds", {"train_pbr": 1, "test": 1}, images_per_scene=2, width=96, height=72,
                      distractors=0)
    assert main(["detector", "train", "--dataset", str(ds), "--out", str(root / "det"), "--iterations", "2",
                 "--batch-size", "2", "--no-progress", "--no-tensorboard", "--device", "cpu", "--threads", "1"]) == 0
    assert main(["train", "--dataset", str(ds), "--obj-id", "1", "--preset", "small", "--input-size", "32",
                 "--batch-size", "2", "--iterations", "2", "--workers", "0", "--no-tensorboard", "--no-progress",
                 "--threads", "1", "--out", str(root / "obj1")]) == 0
    return root, ds


def test_score_writes_the_three_runs_the_detector_and_one_report(trained, capsys):
    root, ds = trained
    out = root / "preds"
    assert main(["score", "--dataset", str(ds), "--checkpoints", str(root / "obj1"), "--detector", str(root / "det"),
                 "--out", str(out), "--no-detector-flip", "--threads", "1"]) == 0
    printed = capsys.readouterr().out
    scores = json.loads((out / "scores.json").read_text())
    for block in (scores, scores["oracle_gt_boxes"], scores["rgbd"]):
        assert 0.0 <= block["bop19"]["AR"] <= 1.0 and "AR_VSD" in block["bop19"]
    assert [Path(b["meta"]["results"]).parent.name for b in (scores, scores["oracle_gt_boxes"], scores["rgbd"])] == [
        "predictions", "predictions_oracle", "predictions_rgbd"]
    assert scores["oracle_gt_boxes"]["meta"]["estimates"] > 0  # GT boxes: an estimate per instance
    assert main(["detector", "eval", "--dataset", str(ds), "--split", "test", "--detections",
                 str(out / "detections" / "test.json"), "--targets", "--out", str(root / "det.json")]) == 0
    alone = json.loads((root / "det.json").read_text())
    assert scores["detector"]["AP"] == pytest.approx(alone["AP"], abs=1e-12)
    assert scores["detector"]["leaderboard"] == "bbox_amodal"
    page = (out / "report" / "index.html").read_text()
    assert "Detector: COCO box AP" in page and "Poses with depth (RGB-D)" in page and "the oracle" in page
    assert f"wrote scores: {out / 'scores.json'}" in printed
    assert f"wrote report: {out / 'report' / 'index.html'}" in printed


def test_score_refuses_a_missing_split_and_an_output_inside_the_dataset(trained, capsys):
    root, ds = trained
    base = ["score", "--dataset", str(ds), "--checkpoints", str(root / "obj1"), "--detector", str(root / "det")]
    assert main([*base, "--split", "val", "--out", str(root / "p2")]) == 2
    assert "--split" in capsys.readouterr().err
    assert main([*base, "--out", str(ds / "preds")]) == 2
    assert "--out" in capsys.readouterr().err
    assert not (ds / "preds").exists()
