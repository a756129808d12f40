"""The 2D detector: box targets round trip, COCO AP on hand-made cases, train -> predict -> eval on the tiny
dataset, resume, the COCO mapping, the BOP19 selection, and bad input."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import torch
import torchvision
from tiny import tiny_dataset

from hccepose.bop import BopDataset, Detection, TestTarget, load_detections, save_detections
from hccepose.cli import main
from hccepose.detect.boxes import BoxDetection
from hccepose.detect.checkpoint import load_detector_checkpoint, save_detector_checkpoint
from hccepose.detect.files import load_any_detections, select_for_targets
from hccepose.detect.network import build_detector, load_pretrained_backbone, preset_config
from hccepose.detect.predictor import Detector, DetectorSource, keep_top_k_per_object, merge_flipped
from hccepose.detect.targets import cell_centres, decode_boxes, detection_loss, encode_targets
from hccepose.evaluate.detections import GTImage, coco_box_ap


def test_box_targets_round_trip():
    boxes = np.array([[10.0, 12.0, 50.0, 40.0], [60.0, 20.0, 90.0, 70.0], [30.0, 30.0, 44.0, 38.0]])
    classes = np.array([0, 1, 0])
    stride, hw = 4, (24, 28)
    t = encode_targets(boxes, classes, 2, hw, stride)
    assert t.heat.max() == 1.0 and (t.heat == 1.0).sum() == 3
    ys, xs = np.mgrid[:hw[0], :hw[1]]
    centres = np.stack([xs, ys]) * stride + stride / 2
    dist = np.concatenate([centres - t.boxes[:2], t.boxes[2:] - centres])  # exact where weight > 0
    logits = torch.logit(torch.from_numpy(t.heat).clamp(1e-6, 1 - 1e-6))[None]
    out_boxes, scores, cls = decode_boxes(logits, torch.from_numpy(dist).float()[None], stride, top_k=3,
                                         vote_window=1)[0]
    order = np.lexsort((out_boxes[:, 0], cls))
    expected = np.lexsort((boxes[:, 0], classes))
    np.testing.assert_allclose(out_boxes[order], boxes[expected], atol=1e-4)
    np.testing.assert_array_equal(cls[order], classes[expected])
    np.testing.assert_allclose(scores, 1.0, atol=1e-5)
    # every box's regression weights sum to 1 (the small box inside the first keeps its own cells)
    assert t.weight.sum() == pytest.approx(3.0, abs=1e-5)
    # the perfect prediction has zero box loss; a shifted one does not
    args = (torch.from_numpy(t.heat)[None], torch.from_numpy(t.boxes)[None], torch.from_numpy(t.weight)[None])
    d = torch.from_numpy(dist).float()[None]
    assert detection_loss(logits, d, *args, stride)["box_loss"].item() == pytest.approx(0.0, abs=1e-5)
    assert detection_loss(logits, d + 5.0, *args, stride)["box_loss"].item() > 0.1


def test_decode_votes_over_the_peak_neighbourhood():
    """A peak's box is the score**2-weighted mean of the 3x3 cells' boxes, per class; the cells of another class
    do not vote, and the map's edge (zero padding) weighs nothing."""
    stride, h, w = 4, 6, 7
    heat = torch.full((1, 2, h, w), 1e-4)
    heat[0, 0, 2, 3], heat[0, 0, 2, 4], heat[0, 0, 3, 3] = 0.9, 0.6, 0.3  # class 0: a peak and two neighbours
    heat[0, 1, 0, 0], heat[0, 1, 0, 1] = 0.8, 0.4  # class 1: a peak in the corner and one neighbour
    centres = cell_centres(h, w, stride).numpy()
    rng = np.random.default_rng(0)
    boxes = np.concatenate([centres - 5.0, centres + 7.0]) + rng.uniform(-2, 2, (4, h, w))
    dist = np.concatenate([centres - boxes[:2], boxes[2:] - centres])
    out_boxes, scores, cls = decode_boxes(torch.logit(heat), torch.from_numpy(dist).float()[None], stride, top_k=2)[0]
    assert list(cls) == [0, 1] and scores == pytest.approx([0.9, 0.8], abs=1e-6)

    def mean(cells: list[tuple[int, int, float]]) -> np.ndarray:
        wts = np.array([p for _, _, p in cells]) ** 2
        return sum(wt * boxes[:, y, x] for wt, (y, x, _) in zip(wts, cells)) / wts.sum()

    others = [(y, x, 1e-4) for y in range(1, 4) for x in range(2, 5) if (y, x) not in {(2, 3), (2, 4), (3, 3)}]
    np.testing.assert_allclose(out_boxes[0], mean([(2, 3, 0.9), (2, 4, 0.6), (3, 3, 0.3), *others]), atol=1e-4)
    corner = [(y, x, 1e-4) for y in range(2) for x in range(2) if (y, x) not in {(0, 0), (0, 1)}]
    np.testing.assert_allclose(out_boxes[1], mean([(0, 0, 0.8), (0, 1, 0.4), *corner]), atol=1e-4)
    # without voting each peak reads its own cell
    own, _, _ = decode_boxes(torch.logit(heat), torch.from_numpy(dist).float()[None], stride, top_k=2,
                             vote_window=1)[0]
    np.testing.assert_allclose(own, boxes[:, [2, 0], [3, 0]].T, atol=1e-4)
    with pytest.raises(ValueError, match="vote_window"):
        decode_boxes(torch.logit(heat), torch.from_numpy(dist).float()[None], stride, vote_window=2)


def test_flip_merge_makes_the_detector_mirror_exact():
    """merge_flipped of an output and its own mirror gives the output back; with ``flip`` a detector (random
    weights, which are not mirror-symmetric) finds on the mirrored image the mirrored boxes with the same
    scores, and its output differs from the plain detector's."""
    torch.manual_seed(0)
    heat, dist = torch.randn(1, 2, 5, 8), torch.rand(1, 4, 5, 8) * 10
    mirror_dist = torch.flip(dist, dims=[3])[:, [2, 1, 0, 3]]
    h, d = merge_flipped(torch.cat([heat, torch.flip(heat, dims=[3])]), torch.cat([dist, mirror_dist]))
    np.testing.assert_allclose(torch.sigmoid(h), torch.sigmoid(heat), atol=1e-6)
    np.testing.assert_allclose(d, dist, atol=1e-5)

    cfg = preset_config("cpu", [1, 2])
    net = build_detector(cfg)
    with torch.no_grad():
        net.heat[-1].bias.fill_(0.0)  # scores around 0.5, so peaks pass min_score
    image = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)  # 48x64 at scale 0.5: no padding
    flipped = Detector(net, cfg, min_score=0.3, max_dets=15, flip=True)
    a, b = flipped.detect(image), flipped.detect(np.ascontiguousarray(image[:, ::-1]))
    assert len(a) == len(b) > 3
    key = lambda d: (d.obj_id, round(d.score, 5))  # noqa: E731
    for da, db in zip(sorted(a, key=key), sorted(b, key=key)):
        assert (da.obj_id, da.score) == (db.obj_id, pytest.approx(db.score, abs=1e-6))
        x, y, w, hh = da.bbox
        np.testing.assert_allclose(db.bbox, (128 - x - w, y, w, hh), atol=1e-3)
    plain = Detector(net, cfg, min_score=0.3, max_dets=15).detect(image)
    assert sorted(d.score for d in plain) != pytest.approx(sorted(d.score for d in a), abs=1e-4)


def _gt() -> list[GTImage]:
    return [GTImage(0, 0, [(0, 0, 100, 100), (200, 200, 100, 100), (400, 0, 50, 50)], [1, 1, 1],
                    [False, False, True])]


def test_coco_ap_hand_made(caplog):
    perfect = [Detection(0, 0, 1, 0.9, (0, 0, 100, 100)), Detection(0, 0, 1, 0.8, (200, 200, 100, 100))]
    s = coco_box_ap(_gt(), perfect)
    assert (s.AP, s.AP50, s.AP75, s.n_gt) == (pytest.approx(1.0), pytest.approx(1.0), pytest.approx(1.0), 2)
    # a detection on the ignored (visib < 0.1) instance is neither a hit nor a false positive
    assert coco_box_ap(_gt(), [*perfect, Detection(0, 0, 1, 0.95, (400, 0, 50, 50))]).AP == pytest.approx(1.0)
    # second box shifted 30 px: IoU 70/130 = 0.54 -> a hit at IoU 0.50 only; recall 0.5 at 0.55 .. 0.95,
    # i.e. 51 of COCO's 101 recall points at precision 1
    shifted = [perfect[0], Detection(0, 0, 1, 0.8, (230, 200, 100, 100))]
    s = coco_box_ap(_gt(), shifted)
    assert s.AP50 == pytest.approx(1.0)
    assert s.AP75 == pytest.approx(51 / 101)
    assert s.AP == pytest.approx((1 + 9 * 51 / 101) / 10)
    assert s.per_object[1]["AP"] == pytest.approx(s.AP)
    with caplog.at_level(logging.WARNING):
        s = coco_box_ap(_gt(), [*perfect, Detection(0, 0, 99, 0.9, (0, 0, 10, 10))])
    assert s.skipped["unknown_category"] == 1 and s.AP == pytest.approx(1.0)
    assert "unknown category" in caplog.text
    assert coco_box_ap(_gt(), []).AP == 0.0


def test_top_k_and_bop19_selection():
    dets = [BoxDetection(1, (0, 0, 1, 1), s) for s in (0.2, 0.9, 0.5)] + [BoxDetection(2, (0, 0, 1, 1), 0.1)]
    assert [d.score for d in keep_top_k_per_object(dets, 1)] == [0.9, 0.1]
    file_dets = [Detection(0, 1, 1, s, (0, 0, 1, 1)) for s in (0.2, 0.9, 0.5)] + [Detection(0, 2, 1, 0.3, (0, 0, 1, 1))]
    kept = select_for_targets(file_dets, [TestTarget(0, 1, 1, 2)])
    assert [d.score for d in kept] == [0.9, 0.5]


def test_plain_coco_needs_a_mapping(tmp_path):
    path = tmp_path / "coco.json"
    path.write_text(json.dumps([{"image_id": 7, "category_id": 1, "bbox": [1, 2, 3, 4], "score": 0.5}]))
    with pytest.raises(ValueError, match="image_id -> \\(scene_id, im_id\\)"):
        load_any_detections(path)
    mapping = tmp_path / "map.json"
    mapping.write_text(json.dumps({"images": [{"id": 7, "file_name": "000003/rgb/000012.png"}]}))
    (d,) = load_any_detections(path, mapping)
    assert (d.scene_id, d.image_id, d.bbox) == (3, 12, (1.0, 2.0, 3.0, 4.0))
    mapping.write_text(json.dumps({"8": [0, 0]}))
    with pytest.raises(ValueError, match="image_id 7 is not in the mapping"):
        load_any_detections(path, mapping)


def test_pretrained_backbone_loads(tmp_path):
    ref = torchvision.models.resnet18(weights=None)
    torch.save(ref.state_dict(), tmp_path / "r18.pt")
    net = build_detector(preset_config("cpu", [1]))
    assert load_pretrained_backbone(net, tmp_path / "r18.pt") > 0
    assert torch.equal(net.stages[2][0].conv1.weight, ref.layer3[0].conv1.weight)
    torch.save({"nothing": torch.zeros(1)}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="no tensor matches"):
        load_pretrained_backbone(net, tmp_path / "bad.pt")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("det") / "ds"
    return tiny_dataset(root, splits={"train_pbr": 1, "test": 1}, images_per_scene=3)


def _train(ds, run, iterations, *extra):
    return main(["detector", "train", "--dataset", str(ds), "--out", str(run), "--iterations", str(iterations),
                 "--batch-size", "2", "--no-progress", "--no-tensorboard", "--device", "cpu", "--threads", "1",
                 *extra])


def test_train_predict_eval_resume(tiny, tmp_path, capsys):
    run = tmp_path / "run"
    assert _train(tiny, run, 2) == 0
    assert load_detector_checkpoint(run)["step"] == 2
    assert _train(tiny, run, 3) == 2  # an existing run without --resume
    assert "--resume: " in capsys.readouterr().err
    assert _train(tiny, run, 3, "--resume") == 0
    ckpt = load_detector_checkpoint(run)
    assert ckpt["step"] == 3 and ckpt["config"].obj_ids == (1,) and ckpt["config"].preset == "cpu"
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if r["kind"] == "train"] == [2, 3]
    assert [(r["step"], r["status"]) for r in records if r["kind"] == "end"] == [(2, "completed"), (3, "completed")]
    out = tmp_path / "dets.json"
    assert main(["detector", "predict", "--dataset", str(tiny), "--split", "test", "--checkpoint", str(run),
                 "--out", str(out), "--min-score", "0", "--top-k", "2"]) == 0
    dets = load_detections(out)
    assert dets and all(d.category_id == 1 and d.bbox[2] > 0 and d.time > 0 for d in dets)
    assert max(sum(1 for d in dets if d.image_id == i) for i in {d.image_id for d in dets}) <= 2
    capsys.readouterr()
    scores = tmp_path / "scores.json"
    assert main(["detector", "eval", "--dataset", str(tiny), "--split", "test", "--detections", str(out),
                 "--out", str(scores)]) == 0
    s = json.loads(scores.read_text())
    assert 0.0 <= s["AP"] <= s["AP50"] <= 1.0 and s["n_gt"] == 3 and "1" in s["per_object"]


def test_bad_input(tiny, tmp_path, capsys, caplog):
    other = tmp_path / "other"
    other.mkdir()
    net = build_detector(preset_config("cpu", [7]))
    save_detector_checkpoint(other / "detector.pt", net, preset_config("cpu", [7]), step=0)
    args = ["detector", "predict", "--dataset", str(tiny), "--split", "test", "--checkpoint", str(other),
            "--out", str(tmp_path / "d.json")]
    assert main(args) == 2
    assert "another dataset" in capsys.readouterr().err and not (tmp_path / "d.json").exists()
    assert main([*args[:-2], "--obj-ids", "1", "--out", str(tmp_path / "d.json")]) == 2
    assert "not for [1]" in capsys.readouterr().err
    # no detection on an image: an empty list, and a source filters by object
    detector = Detector(net, preset_config("cpu", [7]), min_score=0.999)
    assert detector.detect(np.zeros((48, 64, 3), np.uint8)) == []
    with pytest.raises(ValueError, match="trained for objects \\[7\\]"):
        DetectorSource(detector, obj_ids=[1])
    with pytest.raises(ValueError, match="uint8 HxWx3"):
        detector.detect(np.zeros((4, 4), np.uint8))
    # unknown category ids in a detection file: skipped with a warning, the rest scored
    dets = tmp_path / "unknown.json"
    save_detections(dets, [Detection(0, 0, 42, 0.9, (0, 0, 10, 10))])
    with caplog.at_level(logging.WARNING):
        assert main(["detector", "eval", "--dataset", str(tiny), "--split", "test", "--detections", str(dets)]) == 0
    assert json.loads(capsys.readouterr().out)["skipped"]["unknown_category"] == 1
    assert "unknown category" in caplog.text
    assert main(["detector", "eval", "--dataset", str(tiny), "--split", "test", "--detections",
                 str(tmp_path / "missing.json")]) == 2
    assert BopDataset(tiny).models_info  # the dataset itself was left as it was


@pytest.mark.parametrize("preset", ["cpu", "gpu"])
def test_presets_forward(preset):
    cfg = preset_config(preset, [3, 5])
    net = build_detector(cfg).eval()
    with torch.no_grad():
        heat, dist = net(torch.zeros(1, 3, 96, 128))
    assert heat.shape == (1, 2, 24, 32) and dist.shape == (1, 4, 24, 32) and bool((dist > 0).all())
    with pytest.raises(ValueError, match="unknown detector preset"):
        preset_config("tpu", [1])
