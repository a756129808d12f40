"""hccepose predict over a split: the files eval and the report read, and an unreadable image is a logged skip."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from hccepose.bop import BopDataset, load_detections, load_results_csv
from hccepose.core import codec
from hccepose.inference.config import PredictConfig
from hccepose.inference.estimator import Estimator, ObjectNetwork
from hccepose.inference.predict import predict_split
from hccepose.synth import SynthConfig, generate_split


class ConstantCodes(torch.nn.Module):
    """A stand-in network: mask everywhere, mid-grey codes (enough to exercise the writers)."""

    def __init__(self, channels: int, size: int):
        super().__init__()
        self.register_buffer("logits", torch.full((1, channels, size, size), 0.1))
        self.logits[:, 0] = 5.0

    def forward(self, x):
        return self.logits.expand(x.shape[0], -1, -1, -1)


def test_predict_split_writes_outputs_and_skips_bad_images(tmp_path, caplog):
    root = tmp_path / "ds"
    generate_split(SynthConfig(out=root, objects=("drill",), split="test", scenes=1, images_per_scene=3, seed=4,
                               width=160, height=120, supersample=1, distractors=1, progress=False))
    ds = BopDataset(root)
    scene = ds.split("test").scene(0)
    scene.rgb_path(1).write_bytes(b"not an image")
    info = ds.models_info[1]
    c = codec.code_channels("hcce", 8)
    net = ObjectNetwork(1, ConstantCodes(1 + 2 * c, 16), info, "hcce", 8, 32, 16)
    with caplog.at_level(logging.WARNING):
        summary = predict_split(PredictConfig(dataset=root, out=tmp_path / "pred", gt_boxes=True, progress=False),
                                Estimator([net]))
    assert summary.n_failed_images == 1 and summary.n_images == 2
    assert any("image 1" in r.getMessage() for r in caplog.records)
    records = [json.loads(line) for line in (tmp_path / "pred" / "estimates.jsonl").read_text().splitlines()]
    assert records and all(r["source"] == "gt-oracle" for r in records)
    assert {r["im_id"] for r in records} <= {0, 2}
    for r in records:
        assert (tmp_path / "pred" / r["coords_file"]).is_file()
    results = load_results_csv(summary.results_csv)
    assert summary.results_csv.name == "hccepose_ds-test.csv"
    assert len(results) == sum(r["success"] or r["low_confidence"] for r in records)
    per_image = {}
    for res in results:  # one time per image, the image's wall time
        assert per_image.setdefault(res.im_id, res.time) == res.time
    assert all(d.segmentation is not None for d in load_detections(summary.segmentation_json))
    run = json.loads((tmp_path / "pred" / "run.json").read_text())
    assert run["detections"] == "gt-oracle"
    timings = json.loads((tmp_path / "pred" / "timings.json").read_text())
    assert timings["n_images"] == 2 and np.isfinite(timings["network"]["median_ms"])


def test_image_mode_takes_strategy_and_no_coords(tmp_path):
    """``predict --image`` passes --strategy to the estimator and honours --no-coords, like split mode."""
    from pathlib import Path

    from hccepose.bop import write_rgb
    from hccepose.cli import main

    ckpt = Path(__file__).parent / "data" / "checkpoint_v1_lite.pt"  # obj_id 1, lite, 32 -> 16 px
    image = tmp_path / "img.png"
    write_rgb(image, np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8))
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps([{"obj_id": 1, "bbox": [40, 30, 40, 36]}]))
    common = ["predict", "--image", str(image), "--K", "150,150,64,48", "--boxes", str(boxes),
              "--checkpoints", str(ckpt)]
    assert main(common + ["--out", str(tmp_path / "a"), "--strategy", "f", "--no-coords"]) == 0
    run = json.loads((tmp_path / "a" / "run.json").read_text())
    assert run["strategy"] == "f" and run["complete"] is True
    records = [json.loads(line) for line in (tmp_path / "a" / "estimates.jsonl").read_text().splitlines()]
    assert len(records) == 1 and records[0]["coords_file"] is None
    assert not list((tmp_path / "a").glob("coords/*.npz"))
    assert main(common + ["--out", str(tmp_path / "b")]) == 0
    assert json.loads((tmp_path / "b" / "run.json").read_text())["strategy"] == "bfu"
    record = json.loads((tmp_path / "b" / "estimates.jsonl").read_text().splitlines()[0])
    assert (tmp_path / "b" / record["coords_file"]).is_file()


def test_help_texts_name_real_options(capsys):
    """eval --help points at what predict really writes (coords/, --no-coords), not a --save-coords flag;
    report --help says it takes a prediction folder, not a training run directory."""
    from hccepose.cli import main

    assert main(["eval", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split()).replace("- ", "-")  # argparse may wrap at a hyphen
    assert "--save-coords" not in text and "PRED_DIR/coords" in text and "--no-coords" in text
    assert main(["predict", "--help"]) == 0
    assert "--save-coords" not in capsys.readouterr().out
    assert main(["report", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--out folder of `hccepose predict`" in text and "not a training run directory" in text


# ------------------------------------------------------------------------------------- predict --detector

CKPT = Path(__file__).parent / "data" / "checkpoint_v1_lite.pt"  # obj 1, lite, 32 -> 16 px


def _detector_run(folder, obj_ids):
    """An untrained detector checkpoint (RUN/detector.pt) for ``obj_ids``: random boxes, enough for the plumbing."""
    from hccepose.detect.checkpoint import save_detector_checkpoint
    from hccepose.detect.network import build_detector, preset_config

    torch.manual_seed(0)
    cfg = preset_config("cpu", obj_ids)
    folder.mkdir(parents=True)
    save_detector_checkpoint(folder / "detector.pt", build_detector(cfg), cfg, step=0)
    return folder


@pytest.fixture(scope="module")
def det_data(tmp_path_factory):
    from tiny import tiny_dataset

    root = tmp_path_factory.mktemp("predict_det")
    ds = tiny_dataset(root / "ds", {"test": 1}, images_per_scene=2, width=96, height=72, distractors=0)
    return ds, _detector_run(root / "det1", [1]), _detector_run(root / "det7", [7])


def _records(folder):
    return [json.loads(line) for line in (folder / "estimates.jsonl").read_text().splitlines()]


def test_predict_with_detector_end_to_end(det_data, tmp_path, capsys):
    """detector, then the pose network, in one run: results eval reads, a detect stage, the detector as the source,
    and the BOP19 selection (one target instance per image: one estimate per image)."""
    from hccepose.cli import main

    ds, det1, _ = det_data
    out = tmp_path / "pred"
    assert main(["predict", "--dataset", str(ds), "--split", "test", "--checkpoints", str(CKPT), "--detector",
                 str(det1), "--min-score", "0", "--out", str(out), "--iterations", "20"]) == 0
    timings = json.loads((out / "timings.json").read_text())
    assert np.isfinite(timings["detect"]["median_ms"]) and timings["n_images"] == 2
    run = json.loads((out / "run.json").read_text())
    assert run["detections"].startswith("detector:") and run["detections"] != "gt-oracle"
    assert run["detector_checkpoint"] == str(det1 / "detector.pt") and run["bop19_selection"] is True
    assert run["settings"]["iterations"] == 20
    records = _records(out)
    assert len(records) == 2 and {r["im_id"] for r in records} == {0, 1}
    assert all(r["source"].startswith("detector:") and r["obj_id"] == 1 for r in records)
    capsys.readouterr()
    scores = tmp_path / "scores.json"
    assert main(["eval", "--dataset", str(ds), "--split", "test", "--no-vsd", "--results",
                 str(out / "hccepose_ds-test.csv"), "--out", str(scores)]) == 0
    assert "bop19" in json.loads(scores.read_text())


def test_top_k_and_inst_count(det_data, tmp_path):
    """With inst_count 3 every image keeps three boxes of object 1; --top-k 1 keeps one."""
    from hccepose.cli import main

    ds, det1, _ = det_data
    targets = tmp_path / "targets.json"
    targets.write_text(json.dumps([{"scene_id": 0, "im_id": i, "obj_id": 1, "inst_count": 3} for i in (0, 1)]))
    common = ["predict", "--dataset", str(ds), "--checkpoints", str(CKPT), "--detector", str(det1),
              "--min-score", "0", "--targets", str(targets), "--iterations", "5", "--no-coords"]
    assert main(common + ["--out", str(tmp_path / "a")]) == 0
    counts = [sum(r["im_id"] == i for r in _records(tmp_path / "a")) for i in (0, 1)]
    assert counts == [3, 3]
    scores = [r["det_score"] for r in _records(tmp_path / "a") if r["im_id"] == 0]
    assert main(common + ["--out", str(tmp_path / "b"), "--top-k", "1"]) == 0
    kept = _records(tmp_path / "b")
    assert [sum(r["im_id"] == i for r in kept) for i in (0, 1)] == [1, 1]
    assert next(r["det_score"] for r in kept if r["im_id"] == 0) == pytest.approx(max(scores))


def test_detector_for_other_objects_is_an_error_before_any_image(det_data, tmp_path, capsys, monkeypatch):
    from hccepose.bop.dataset import BopScene
    from hccepose.cli import main

    ds, _, det7 = det_data
    monkeypatch.setattr(BopScene, "read_rgb", lambda *a, **k: pytest.fail("an image was read"))
    out = tmp_path / "pred"
    assert main(["predict", "--dataset", str(ds), "--checkpoints", str(CKPT), "--detector", str(det7),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "objects [7]" in err and "objects [1]" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_estimator_detector_and_images_without_detections(det_data, tmp_path, caplog):
    """predict_split with an Estimator that holds a detector (no other source): an image without boxes is a
    logged note and no estimate, not an error."""
    ds, _, _ = det_data

    class NoBoxes:
        name, obj_ids = "detector:none", (1,)

        def detect(self, image):
            return []

    info = BopDataset(ds).models_info[1]
    c = codec.code_channels("hcce", 8)
    est = Estimator([ObjectNetwork(1, ConstantCodes(1 + 2 * c, 16), info, "hcce", 8, 32, 16)], detector=NoBoxes())
    with caplog.at_level(logging.INFO):
        summary = predict_split(PredictConfig(dataset=ds, out=tmp_path / "pred", progress=False), est)
    assert summary.n_images == 2 and summary.n_estimates == 0 and summary.n_failed_images == 0
    assert "no detections" in caplog.text
    assert "detect" in summary.timings
    assert json.loads((tmp_path / "pred" / "run.json").read_text())["images_without_detections"] == 2


# ------------------------------------------------------------------------------------------ the steps alone


def test_predict_config_checks_its_fields_and_loads_flat_settings():
    """PredictConfig's limits come from its fields' metadata (the ConfigError names the field); the cross-field
    rules name one of the fields; a flat mapping fills the inference section; leaf names are unique (one flag
    each)."""
    from hccepose.cli.flags import flag_name
    from hccepose.config import ConfigError, leaves

    for bad, field in (({"min_score": 2.0}, "min_score"), ({"top_k": 0}, "top_k"), ({"max_images": 0}, "max_images"),
                       ({"pnp_threads": 0}, "pnp_threads"), ({"runtime": "tensorrt"}, "runtime"),
                       ({"gt_boxes": True, "top_k": 2}, "gt_boxes"), ({"gt_boxes": True, "detector": "d"}, "detector"),
                       ({"method": "a_b"}, "method"), ({"split": "../x"}, "split"), ({"threads": "many"}, "threads")):
        with pytest.raises(ConfigError) as err:
            PredictConfig(**bad)
        assert err.value.field == field, bad
    cfg = PredictConfig.from_dict({"checkpoints": ["a.pt"], "strategy": "f", "depth_iterations": 9, "top_k": 3})
    assert (cfg.checkpoints, cfg.inference.pnp.strategy, cfg.inference.rgbd.depth_iterations, cfg.top_k) == \
        (("a.pt",), "f", 9, 3)
    assert PredictConfig(out=Path("o"), checkpoints=[Path("a.pt")]).out == "o"  # paths kept as strings
    flags = [flag_name(path) for path, _, _ in leaves(PredictConfig)]
    assert len(flags) == len(set(flags))
    assert PredictConfig(method="m", depth=True).results_method() == "m-rgbd"


def test_check_inputs_names_each_missing_path_before_anything_is_loaded(tmp_path):
    from hccepose.config import ConfigError
    from hccepose.core.errors import MissingPathError
    from hccepose.inference.predict import check_inputs

    (tmp_path / "ds").mkdir()
    ok = {"out": str(tmp_path / "o"), "dataset": str(tmp_path / "ds"), "gt_boxes": True}
    check_inputs(PredictConfig(**ok), split_mode=True)
    for change, field in (({"checkpoints": [str(tmp_path / "none.pt")]}, "checkpoints"),
                          ({"dataset": str(tmp_path / "none")}, "dataset"),
                          ({"gt_boxes": False, "detections": str(tmp_path / "d.json")}, "detections"),
                          ({"gt_boxes": False, "detector": str(tmp_path / "run")}, "detector"),
                          ({"targets": str(tmp_path / "t.json")}, "targets")):
        with pytest.raises(MissingPathError) as err:
            check_inputs(PredictConfig(**{**ok, **change}), split_mode=True)
        assert err.value.field == field
    with pytest.raises(ConfigError) as err:
        check_inputs(PredictConfig(out="o"), split_mode=True)
    assert err.value.field == "dataset"
    check_inputs(PredictConfig(out="o"), split_mode=False)  # the image mode needs no dataset


def test_the_box_source_is_exactly_one():
    from hccepose.config import ConfigError
    from hccepose.inference.boxes import given_detector

    class Det:
        name, obj_ids = "det", (1,)

        def detect(self, image):
            return []

    est = Estimator([], detector=None)
    with pytest.raises(ConfigError, match="exactly one box source"):
        given_detector(PredictConfig(), est)  # none at all
    est.detector = Det()
    assert given_detector(PredictConfig(), est) is est.detector  # the estimator's own
    assert given_detector(PredictConfig(gt_boxes=True), est) is None  # a named source wins


def test_the_run_record_counts_what_fell_back_to_rgb(caplog):
    from hccepose.inference.predict import Tally, finish_record
    from hccepose.inference.records import run_metadata

    est = Estimator([ObjectNetwork(1, ConstantCodes(1 + 2 * codec.code_channels("hcce", 8), 16), None, "hcce", 8,
                                   32, 16)], strategy="bf")
    meta = run_metadata(est, ["a.pt"], "m", "cpu", split="test")
    assert (meta["method"], meta["checkpoints"], meta["split"], meta["strategy"]) == ("m", ["a.pt"], "test", "bf")
    assert meta["settings"]["strategy"] == "bf" and "depth_threshold" in meta["settings"]
    assert finish_record(meta, False, Tally(depth_fallbacks=0))["modality"] == "rgb"
    with caplog.at_level(logging.WARNING):
        rec = finish_record(meta, True, Tally(depth_fallbacks=2))
    assert (rec["modality"], rec["depth_fallbacks"]) == ("rgbd", 2) and "2 estimates kept their RGB pose" in caplog.text
