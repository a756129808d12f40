"""Every object of a dataset in one command: one run folder per object, a summary, resume per object (a
finished object skipped, an interrupted one continued), one process per device, and predict over the folder."""

from __future__ import annotations

import json
import os

import pytest
from tiny import coloured_box

from hccepose.bop.models_dir import save_models_dir
from hccepose.model.checkpoint import load_checkpoint
from hccepose.train.config import TrainConfig
from hccepose.train.objects import object_dir, parse_obj_ids, train_objects


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """Two boxes of different sizes (ids 1 and 2), both among the targets of the 2 x 3 train images."""
    from hccepose.synth.generate import SynthConfig, generate_split

    root = tmp_path_factory.mktemp("two_objects") / "ds"
    save_models_dir(root / "models", {1: coloured_box(), 2: coloured_box((50.0, 36.0, 24.0))})
    generate_split(SynthConfig(out=root, split="train_pbr", scenes=2, images_per_scene=3, seed=1,
                               models_dir=root / "models", width=160, height=120, targets_per_scene=(2, 2),
                               distractors=0, progress=False, overwrite=True))
    seen = {o["obj_id"] for s in (root / "train_pbr").glob("0*")
            for v in json.loads((s / "scene_gt.json").read_text()).values() for o in v}
    assert seen == {1, 2}
    return root


def _cfg(root, **changes) -> TrainConfig:
    base = dict(dataset=str(root), preset="small", input_size=32, batch_size=2, iterations=3, workers=0,
                log_interval=1, progress=False, tensorboard=False, seed=1, checkpoint_interval=100, threads="1",
                device="cpu")
    base.update(changes)
    return TrainConfig.from_dict(base)


def test_parse_obj_ids():
    assert parse_obj_ids("all", [3, 1, 2]) == [1, 2, 3]
    assert parse_obj_ids("2, 1,2", [1, 2, 3]) == [1, 2]
    with pytest.raises(ValueError, match=r"obj_ids: object\(s\) \[7\]"):
        parse_obj_ids("1,7", [1, 2])
    with pytest.raises(ValueError, match="comma-separated"):
        parse_obj_ids("one", [1])


def test_every_object_trained_then_resumed_per_object(root, tmp_path):
    out = tmp_path / "runs"
    summary = train_objects(_cfg(root), [1, 2], out)
    assert summary["finished"] and summary["counts"] == {"completed": 2}
    for obj_id in (1, 2):
        ckpt = load_checkpoint(object_dir(out, obj_id) / "last.pt")
        assert (ckpt.obj_id, ckpt.step) == (obj_id, 3)
    assert json.loads((out / "summary.json").read_text())["objects"][1]["obj_id"] == 2
    with pytest.raises(ValueError, match="out: .*resume to continue"):  # never silently over an earlier run
        train_objects(_cfg(root), [1, 2], out)
    # object 2 interrupted: its result gone, its checkpoint at step 3 of now 5; object 1 finished: skipped
    (object_dir(out, 2) / "result.json").unlink()
    before = (object_dir(out, 1) / "last.pt").stat().st_mtime_ns
    again = train_objects(_cfg(root, iterations=5), [1, 2], out, resume=True)
    first, second = again["objects"]
    assert first["skipped"] and first["steps"] == 3 and (object_dir(out, 1) / "last.pt").stat().st_mtime_ns == before
    assert not second["skipped"] and second["resumed"] and second["steps"] == 5
    assert load_checkpoint(object_dir(out, 2) / "last.pt").step == 5


def test_a_failing_object_is_recorded_and_the_others_go_on(root, tmp_path):
    summary = train_objects(_cfg(root, split="no_such_split"), [1], tmp_path / "r")
    assert not summary["finished"] and summary["counts"] == {"failed": 1}
    assert "no_such_split" in summary["objects"][0]["error"]


@pytest.mark.slow
def test_one_process_per_device_and_predict_finds_every_run(root, tmp_path):
    """Two workers (two CPU 'devices' stand in for two GPUs: the same subprocess path), then predict over the
    folder loads both objects' checkpoints."""
    from hccepose.inference.predict import expand_checkpoints

    out = tmp_path / "runs"
    os.environ["OMP_NUM_THREADS"] = "1"
    summary = train_objects(_cfg(root, iterations=1), [1, 2], out, devices=["cpu", "cpu"])
    assert summary["finished"], summary
    assert sorted(o["obj_id"] for o in summary["objects"]) == [1, 2]
    assert [load_checkpoint(object_dir(out, i) / "last.pt").step for i in (1, 2)] == [1, 1]
    assert expand_checkpoints([out]) == [object_dir(out, 1), object_dir(out, 2)]


def test_cli_obj_ids_and_predict_checkpoints_runs(root, tmp_path):
    from hccepose.cli import main

    out = tmp_path / "runs"
    args = ["train", "--dataset", str(root), "--obj-ids", "all", "--preset", "small", "--input-size", "32",
            "--batch-size", "2", "--iterations", "2", "--workers", "0", "--no-progress", "--no-tensorboard",
            "--threads", "1", "--device", "cpu", "--out", str(out)]
    assert main(args) == 0
    assert json.loads((out / "summary.json").read_text())["counts"] == {"completed": 2}
    assert main(args + ["--resume"]) == 0  # both finished: skipped
    assert main(args) == 2  # without --resume over earlier runs: refused
    assert main([*args, "--obj-id", "1"]) == 2
    bad = list(args)
    bad[bad.index("all")] = "1,9"
    assert main(bad) == 2
    pred = tmp_path / "pred"
    assert main(["predict", "--dataset", str(root), "--split", "train_pbr", "--checkpoints", str(out),
                 "--gt-boxes", "--out", str(pred), "--max-images", "1"]) == 0
    run = json.loads((pred / "run.json").read_text())
    assert run["checkpoints"] == [str(object_dir(out, 1)), str(object_dir(out, 2))]
