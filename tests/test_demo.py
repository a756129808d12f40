"""The demo at tiny sizes: every stage runs (detector, pose network, predictions from the detections and from GT
boxes), outputs land where the README says, a second run reuses the cached dataset and networks, --fresh
rebuilds, and the same seed gives the same scores."""

from __future__ import annotations

import json
from dataclasses import replace

from hccepose.bop import Detection
from hccepose.demo import DemoConfig, run_demo
from hccepose.pipeline import median_image_ms

TIMINGS = ("eval_seconds", "timings_ms", "time")


def tiny(out, **kw) -> DemoConfig:
    return DemoConfig(out=str(out), iterations=4, detector_iterations=3, train_scenes=1, val_scenes=1, test_scenes=1,
                      images_per_scene=2, test_images_per_scene=2, width=160, height=120, batch_size=2, workers=0,
                      loader_workers=0, progress=False, **kw)


def without_timings(value):
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items() if k not in TIMINGS}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    return value


def test_demo_runs_without_the_oracle_and_caches(tmp_path):
    cfg = tiny(tmp_path / "demo")
    first = run_demo(cfg)
    out = tmp_path / "demo"
    assert first["synth"]["cached"] is False and first["training"]["cached"] is False
    assert first["detector_training"]["cached"] is False and first["detector_training"]["steps"] == 3
    assert first["training"]["steps"] == 4 and first["training"]["status"] == "completed"
    for split in ("train_pbr", "val", "test"):
        assert (out / "dataset" / split).is_dir()
    scores = json.loads((out / "scores.json").read_text())
    for key in ("bop19", "add_s", "adi", "coords", "segm", "per_object", "detector", "oracle_gt_boxes"):
        assert key in scores
    for block in (scores, scores["oracle_gt_boxes"]):
        assert 0.0 <= block["bop19"]["AR"] <= 1.0 and 0.0 <= block["add_s"]["recall_0.1d"] <= 1.0
    assert scores["detector"]["n_images"] == scores["detector"]["images"] == 2  # the test split's 2 images
    assert 0.0 <= scores["detector"]["AP50"] <= 1.0
    # the predictions are from the detections file, the oracle's from GT boxes
    run = json.loads((out / "predictions" / "run.json").read_text())
    oracle = json.loads((out / "predictions_oracle" / "run.json").read_text())
    assert "test.json" in json.dumps(run) and "gt" in json.dumps(oracle).lower()
    assert scores["oracle_gt_boxes"]["targets"] == scores["targets"]
    html = (out / "report" / "index.html").read_text()
    assert "oracle" in html.lower() and "detector" in html.lower()
    first_files = {name: (out / name).read_text() for name in ("scores.json", "predictions_oracle/estimates.jsonl",
                                                                "detections/test.json")}
    mtime = (out / "run" / "last.pt").stat().st_mtime
    second = run_demo(cfg)
    assert second["synth"]["cached"] is True and second["training"]["cached"] is True
    assert second["detector_training"]["cached"] is True
    assert (out / "run" / "last.pt").stat().st_mtime == mtime
    cfg = replace(cfg, fresh=True)
    third = run_demo(cfg)
    assert third["synth"]["cached"] is False and third["training"]["cached"] is False
    # the same seed, rebuilt from nothing: the same losses, poses and scores to the last digit (timings aside)
    for stage in ("training", "detector_training"):
        assert third[stage]["final_loss"] == first[stage]["final_loss"]
    again = {name: (out / name).read_text() for name in first_files}
    assert without_timings(json.loads(again["scores.json"])) == without_timings(json.loads(first_files["scores.json"]))
    oracle = "predictions_oracle/estimates.jsonl"
    assert [without_timings(json.loads(line)) for line in again[oracle].splitlines()] == \
        [without_timings(json.loads(line)) for line in first_files[oracle].splitlines()]
    assert without_timings(json.loads(again["detections/test.json"])) == \
        without_timings(json.loads(first_files["detections/test.json"]))


def test_median_detector_time_is_per_image():
    # two detections of one image carry that image's time once; the median of 10, 30, 40 ms is 30
    dets = [Detection(1, 0, 1, 0.9, (0, 0, 5, 5), time=0.010), Detection(1, 0, 2, 0.8, (0, 0, 5, 5), time=0.010),
            Detection(1, 1, 1, 0.9, (0, 0, 5, 5), time=0.030), Detection(2, 0, 1, 0.9, (0, 0, 5, 5), time=0.040)]
    assert median_image_ms(dets) == 30.0
    assert median_image_ms([]) is None


def test_demo_renderer_reaches_every_synth_split_and_the_dataset_key(tmp_path, monkeypatch):
    import hccepose.synth as synth
    from hccepose.demo import build_dataset

    seen = []

    class _Summary:
        def as_dict(self):
            return {}

    monkeypatch.setattr(synth, "generate_split", lambda cfg: seen.append(cfg) or _Summary())
    cfg = DemoConfig(out=str(tmp_path), renderer="cycles", device="cuda")
    build_dataset(cfg, "cup", tmp_path / "dataset")
    assert [(c.split, c.renderer, c.device) for c in seen] == [("train_pbr", "cycles", "cuda"),
                                                              ("val", "cycles", "cuda"), ("test", "cycles", "cuda")]
    key = json.loads((tmp_path / "dataset" / "demo_dataset.json").read_text())
    assert key["renderer"] == "cycles"
    seen.clear()
    build_dataset(DemoConfig(out=str(tmp_path)), "cup", tmp_path / "dataset2")
    assert {c.renderer for c in seen} == {"raster"} and "renderer" not in json.loads(
        (tmp_path / "dataset2" / "demo_dataset.json").read_text())
