"""Bad input, every subcommand: a table of cases (argv, exit code, words in the message) run in-process through
``hccepose.cli.main``, each checked to change no file outside its own ``--out``; then property-based fuzzing of
the BOP readers and the results/detections parsers (any input parses or raises BopFormatError/ValueError)."""

from __future__ import annotations

import json
import logging
import math
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tiny import coloured_box, tiny_dataset

from hccepose import cli
from hccepose.bop import (
    BopFormatError,
    GTInstance,
    PoseResult,
    load_detections,
    load_models_info,
    load_results_csv,
    load_scene_camera,
    load_scene_gt,
    load_scene_gt_info,
    load_test_targets,
    results_filename,
    save_results_csv,
)
from hccepose.bop.models_dir import save_models_dir
from hccepose.core.io import OWNED_MARKER, atomic_write_text, check_complete, mark_owned, prepare_output_folder
from hccepose.mesh import Mesh, save_mesh

# ------------------------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """Shared inputs: a tiny dataset with a test split, a results CSV of its GT poses, meshes, junk files."""
    root = tmp_path_factory.mktemp("bad_input")
    ds = tiny_dataset(root / "ds", {"test": 1}, images_per_scene=2, width=96, height=72, distractors=0)
    from hccepose.bop import BopDataset

    split = BopDataset(ds).split("test")
    results = [PoseResult(0, im, g.obj_id, 1.0, g.R, g.t, 0.1) for im in split.scene(0).image_ids
               for g in split.scene(0).gt(im)]
    save_results_csv(root / results_filename("m", "ds", "test"), results)
    (root / "junk.bin").write_bytes(b"\x80\x04not a pickle at all" * 10)
    (root / "junk.yaml").write_text("{ this: is: not yaml ]")
    (root / "hello.ply").write_text("hello, not a mesh\n")
    box = coloured_box()
    save_mesh(box, root / "box.ply")
    save_mesh(Mesh(box.vertices / 1000.0, box.faces, None, None, None, "metres"), root / "metres.ply")
    flat = box.vertices * np.array([1.0, 1.0, 0.005])
    save_mesh(Mesh(flat, box.faces, None, None, None, "flat"), root / "flat.ply")
    save_mesh(Mesh(box.vertices, box.faces[:-4], None, None, None, "open"), root / "open.ply")
    degenerate = np.concatenate([box.faces, np.repeat(box.faces[:1, [0, 0, 1]], 20, axis=0)])
    save_mesh(Mesh(box.vertices, degenerate, None, None, None, "degenerate"), root / "degenerate.ply")
    (root / "bad_results.csv").write_text("a,b,c\n1,2,3\n")
    rows = "scene_id,im_id,obj_id,score,R,t,time\n0,0,1,1.0,2 0 0 0 2 0 0 0 2,0 0 500,0.1\n"
    (root / "nonrot.csv").write_text(rows)
    eye = "1 0 0 0 1 0 0 0 1"
    (root / "other.csv").write_text(f"scene_id,im_id,obj_id,score,R,t,time\n7,0,1,1.0,{eye},0 0 500,0.1\n")
    (root / "garbage.json").write_text("{not json")
    return root


def _copy_ds(base: Path, case: Path, edit: Callable[[Path], None]) -> None:
    shutil.copytree(base / "ds", case / "ds")
    edit(case / "ds")


def _edit_json(path: Path, change: Callable[[object], object]) -> None:
    data = json.loads(path.read_text())
    path.write_text(json.dumps(change(data)))


def _gt_info_short(ds: Path) -> None:
    _edit_json(ds / "test/000000/scene_gt_info.json", lambda d: {k: v[:0] for k, v in d.items()})


def _gt_info_long(ds: Path) -> None:
    _edit_json(ds / "test/000000/scene_gt_info.json", lambda d: {k: v + v for k, v in d.items()})


def _models_info(key: str, value: object) -> Callable[[Path], None]:
    def edit(ds: Path) -> None:
        for folder in ("models", "models_eval"):
            path = ds / folder / "models_info.json"
            if path.is_file():
                _edit_json(path, lambda d: {k: {**v, key: value} for k, v in d.items()})
    return edit


def _gt_without_model(ds: Path) -> None:
    def add(d: dict) -> dict:
        return {k: v + [{**v[0], "obj_id": 5}] for k, v in d.items()}

    _edit_json(ds / "test/000000/scene_gt.json", add)
    _edit_json(ds / "test/000000/scene_gt_info.json", lambda d: {k: v + v[:1] for k, v in d.items()})
    ds.joinpath("targets1.json").write_text(json.dumps(
        [{"scene_id": 0, "im_id": int(k), "obj_id": 1, "inst_count": 1}
         for k in json.loads((ds / "test/000000/scene_gt.json").read_text())]))


def _depth_scale_zero(ds: Path) -> None:
    _edit_json(ds / "test/000000/scene_camera.json", lambda d: {k: {**v, "depth_scale": 0.0} for k, v in d.items()})


def _rgb_resized(ds: Path) -> None:
    import cv2

    for f in (ds / "test/000000/rgb").iterdir():
        img = cv2.imread(str(f))
        cv2.imwrite(str(f), cv2.resize(img, (48, 36)))


def _incomplete_pred(case: Path) -> None:
    pred = case / "pred"
    prepare_output_folder(pred, "hccepose predict", ["run.json", "x.csv"], "run.json", "test")
    shutil.copy(case.parent / results_filename("m", "ds", "test"), pred / results_filename("m", "ds", "test"))
    (pred / "coords").mkdir()


def _complete_pred(case: Path, coords_file: str = "../../secret.npz") -> None:
    pred = case / "pred"
    prepare_output_folder(pred, "hccepose predict", ["run.json"], "run.json", "test")
    record = {"scene_id": 0, "im_id": 0, "obj_id": 1, "score": 1.0, "success": True, "R": np.eye(3).ravel().tolist(),
              "t": [0, 0, 500], "bbox": [0, 0, 5, 5], "det_score": 1.0, "source": "gt-oracle",
              "coords_file": coords_file}
    (pred / "estimates.jsonl").write_text(json.dumps(record) + "\n")
    (pred / "scores.json").write_text(json.dumps({"bop19": {"AR": 0.5}, "targets": 1}))
    (pred / "scores_estimates.jsonl").write_text(json.dumps(
        {"scene_id": 0, "im_id": 0, "obj_id": 1, "rank": 0, "score": 1.0, "gt_id": 0, "mssd_mm": 1.0,
         "mspd_px": 1.0, "add_s_mm": 1.0, "adi_mm": 1.0, "diameter": 80.0}) + "\n")
    (case / "secret.npz").write_bytes(b"outside")
    (pred / "run.json").write_text(json.dumps({"method": "m", "complete": True}))


def _user_folder(name: str, *files: str) -> Callable[[Path], None]:
    def make(case: Path) -> None:
        for f in files:
            p = case / name / f
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text("the user's own file")
    return make


def _targets(**change: int) -> Callable[[Path], None]:
    def setup(case: Path) -> None:
        (case / "t.json").write_text(json.dumps([{"scene_id": 0, "im_id": 0, "obj_id": 1, "inst_count": 1,
                                                   **change}]))
    return setup


def _gt_far(ds: Path) -> None:
    _edit_json(ds / "test" / "000000" / "scene_gt.json",
               lambda d: {k: [{**e, "cam_t_m2c": [0.0, 0.0, 1e308]} for e in v] for k, v in d.items()})


def _far_results(case: Path) -> None:
    eye = "1 0 0 0 1 0 0 0 1"
    (case / "m_ds-test.csv").write_text(f"scene_id,im_id,obj_id,score,R,t,time\n0,0,1,1.0,{eye},0 0 1e308,0.1\n")


def _other_object_checkpoint(case: Path) -> None:
    import torch

    from hccepose.core.model_info import ModelInfo
    from hccepose.model import build_network
    from hccepose.model.checkpoint import Checkpoint, save_checkpoint
    from hccepose.model.network import NetworkConfig

    net = NetworkConfig(backbone="lite", input_size=32, output_size=16, aspp_channels=8, decoder_channels=8,
                        aspp_dilations=(2, 4, 6), widths=(4, 4, 8, 8))
    torch.manual_seed(0)
    info = ModelInfo(diameter=80.0, min_xyz=[-30.0, -20.0, -15.0], size_xyz=[60.0, 40.0, 30.0])
    save_checkpoint(Checkpoint(network=net, obj_id=7, info=info, weights=build_network(net).state_dict(),
                               crop_scale=1.5, decode_levels=5, config={"obj_id": 7}, step=1), case / "obj7.pt")


def _obj_missing_texture(case: Path) -> None:
    (case / "a.mtl").write_text("newmtl m\nmap_Kd missing.png\n")
    (case / "a.obj").write_text("mtllib a.mtl\nusemtl m\nv 0 0 0\nv 40 0 0\nv 0 40 0\nv 0 0 40\nvt 0 0\nvt 1 0\n"
                                "vt 0 1\nvt 1 1\nf 1/1 2/2 3/3\nf 1/1 2/2 4/4\nf 1/1 3/3 4/4\nf 2/2 3/3 4/4\n")


# ------------------------------------------------------------------------------------------------ the catalogue


@dataclass
class Case:
    """One bad input: ``argv`` ({base}, {case}, {out} filled in), the exit code and words expected in the
    message (stderr + log), a setup writing into the case's folder, and files that must survive."""

    name: str
    argv: str
    code: int = 2
    words: tuple[str, ...] = ()
    setup: Callable[[Path], None] | None = None
    keep: tuple[str, ...] = ()  # files under the case folder that must be left as they were
    extra: dict = field(default_factory=dict)


SYN = "synth --objects drill --scenes 1 --images-per-scene 1 --no-progress --out {out}"
EVAL = "eval --dataset {base}/ds --split test --no-vsd --results {base}/m_ds-test.csv --out {out}/scores.json"
PRED = "predict --checkpoints {base}/junk.bin --dataset {base}/ds --gt-boxes --out {out}"
TRAIN = "train --dataset {base}/ds --obj-id 1 --split test --preset lite --iterations 1 --workers 0 --out {out}"
DEMO = "demo --out {out} --iterations 2 --train-scenes 1 --test-scenes 1"

SCORE = "score --dataset {base}/ds --checkpoints {base}/junk.bin --detector {base}/junk.bin --out {out}"
TRACK = "track --checkpoints {base}/junk.bin --detector {base}/junk.bin --out {out}"


def _track_files(case: Path) -> None:
    """A file named .mp4 that is no video, a good and a 2 x 2 camera matrix, a folder of one black frame."""
    import cv2

    (case / "v.mp4").write_text("not a video\n")
    (case / "k.json").write_text(json.dumps({"cam_K": [500, 0, 48, 0, 500, 36, 0, 0, 1]}))
    (case / "k22.json").write_text("[[1, 0], [0, 1]]")
    (case / "frames").mkdir()
    cv2.imwrite(str(case / "frames" / "000000.png"), np.zeros((72, 96, 3), np.uint8))


CASES = [
    # ---- synth
    Case("synth split dot", SYN + " --split . --overwrite", words=("--split", "plain name")),
    Case("synth split up", SYN + " --split ../x", words=("plain name",)),
    Case("synth split absolute", SYN + " --split /tmp/x", words=("plain name",)),
    Case("synth split empty", SYN + " --split=", words=("plain name",)),
    Case("synth width huge", SYN + " --width 100000", words=("--width", "8192")),
    Case("synth height zero", SYN + " --height 0", words=("--height",)),
    Case("synth width text", SYN + " --width abc", words=("--width", "invalid int")),
    Case("synth scenes zero", SYN + " --scenes 0", words=("--scenes", ">= 1")),
    Case("synth scenes negative", SYN + " --scenes -3", words=("--scenes",)),
    Case("synth images zero", SYN + " --images-per-scene 0", words=("--images-per-scene",)),
    Case("synth workers zero", SYN + " --workers 0", words=("--workers",)),
    Case("synth min-visib", SYN + " --min-visib 1.5", words=("--min-visib", "<= 1")),
    Case("synth targets order", SYN + " --targets 3 1", words=("--targets-per-scene",)),
    Case("synth seed negative", SYN + " --seed -1", words=("--seed",)),
    Case("synth distractors negative", SYN + " --distractors -2", words=("--distractors",)),
    Case("synth unknown object", "synth --objects nosuch --out {out}", words=("unknown", "nosuch")),
    Case("synth models missing", "synth --models {case}/none --out {out}", words=("not a folder",)),
    Case("synth obj-ids 99", SYN + " --obj-ids 99", words=("99",)),
    Case("synth split exists", "synth --objects drill --out {base}/ds --split test --no-progress",
         words=("exists", "--overwrite")),
    Case("synth overwrite foreign split", "synth --objects drill --out {case}/user --split test --overwrite "
         "--no-progress", words=("not made by hccepose",), setup=_user_folder("user/test", "000000/keep.txt"),
         keep=("user/test/000000/keep.txt",)),
    # ---- models
    Case("models nothing", "models", words=("give --out",)),
    Case("models mesh missing", "models --meshes {case}/none.ply --out {out}", words=("no such file",)),
    Case("models unknown builtin", "models --builtin nosuch --out {out}", words=("unknown", "nosuch")),
    Case("models id zero", "models --builtin drill --ids 0 --out {out}", words=("positive",)),
    Case("models ids count", "models --builtin drill --ids 1 2 --out {out}", words=("2 ids for 1",)),
    Case("models scale zero", "models --meshes {base}/box.ply --scale 0 --out {out}", words=("scale",)),
    Case("models garbage mesh", "models --meshes {base}/hello.ply --out {out}", words=("hello.ply",)),
    Case("models metre-scale warns", "models --meshes {base}/metres.ply --out {out}", code=0,
         words=("metre-scale", "diameter", "-> 1")),
    Case("models metre-scale strict", "models --meshes {base}/metres.ply --strict --out {out}",
         words=("--strict", "metre-scale")),
    Case("models flat warns", "models --meshes {base}/flat.ply --out {out}", code=0, words=("flat", "z side")),
    Case("models flat strict", "models --meshes {base}/flat.ply --strict --out {out}", words=("flat",)),
    Case("models open strict", "models --meshes {base}/open.ply --strict --out {out}",
         words=("not watertight", "boundary edge")),
    Case("models degenerate strict", "models --meshes {base}/degenerate.ply --strict --out {out}",
         words=("degenerate", "zero area")),
    Case("models foreign folder", "models --builtin drill --out {case}/user", words=("refusing", "obj_000001.ply"),
         setup=_user_folder("user", "obj_000001.ply"), keep=("user/obj_000001.ply",)),
    Case("models prints ids", "models --builtin drill cup --out {out}", code=0, words=("drill -> 1", "cup -> 2")),
    Case("models obj missing texture", "models --meshes {case}/a.obj --out {out}", code=0,
         words=("texture",), setup=_obj_missing_texture),
    # ---- train (all rejected before the data is indexed)
    Case("train no dataset", "train --obj-id 1", words=("no dataset",)),
    Case("train dataset missing", "train --dataset {case}/none --obj-id 1", words=("--dataset", "no such folder")),
    Case("train obj-id 99", TRAIN.replace("--obj-id 1", "--obj-id 99"), words=("--obj-id 99",)),
    Case("train batch zero", TRAIN + " --batch-size 0", words=("--batch-size", ">= 1")),
    Case("train iterations zero", TRAIN.replace("--iterations 1", "--iterations 0"), words=("iterations",)),
    Case("train minutes negative", TRAIN + " --minutes -1", words=("minutes",)),
    Case("train device cuda:99", TRAIN + " --device cuda:99", words=("--device",)),
    Case("train device tpu", TRAIN + " --device tpu", words=("device",)),
    Case("train pretrained missing", TRAIN + " --pretrained {case}/none.pth", words=("--pretrained",)),
    Case("train config missing", TRAIN + " --config {case}/none.yaml", words=("none.yaml",)),
    Case("train config garbage", TRAIN + " --config {base}/junk.yaml", words=("junk.yaml",)),
    Case("train split up", TRAIN.replace("--split test", "--split ../x"), words=("plain name",)),
    # ---- predict
    Case("predict method up", PRED + " --method ../../x", words=("--method", "plain name")),
    Case("predict method underscore", PRED + " --method a_b", words=("'_'",)),
    Case("predict max-images negative", PRED + " --max-images -1", words=("--max-images", ">= 1")),
    Case("predict max-images zero", PRED + " --max-images 0", words=("--max-images",)),
    Case("predict threads zero", PRED + " --threads 0", words=("--threads", "positive integer")),
    Case("predict threads text", PRED + " --threads many", words=("--threads", "auto")),
    Case("predict checkpoint missing", PRED.replace("{base}/junk.bin", "{case}/none.pt"), words=("--checkpoints",)),
    Case("predict checkpoint garbage", PRED, words=("junk.bin",)),
    Case("predict device cuda:99", PRED + " --device cuda:99", words=("--device",)),
    Case("predict no source", "predict --checkpoints {base}/junk.bin --out {out}", words=("--dataset",)),
    Case("predict no boxes", "predict --checkpoints {base}/junk.bin --dataset {base}/ds --out {out}",
         words=("--detections",)),
    Case("predict split dot", PRED + " --split .", words=("--split", "plain name")),
    Case("predict dataset missing", PRED.replace("{base}/ds", "{case}/none"), words=("--dataset",)),
    Case("predict detections missing", "predict --checkpoints {base}/junk.bin --dataset {base}/ds --detections "
         "{case}/none.json --out {out}", words=("--detections",)),
    Case("predict bad K", "predict --checkpoints {base}/junk.bin --image {base}/box.ply --K 1,2,3 --boxes "
         "{base}/garbage.json --out {out}", words=("--K",)),
    Case("predict iterations zero", PRED + " --iterations 0", words=("iterations", ">= 1")),
    Case("predict threshold-px zero", PRED + " --threshold-px 0", words=("--threshold-px", "> 0")),
    Case("predict mask-threshold one", PRED + " --mask-threshold 1", words=("--mask-threshold",)),
    Case("predict strategy unknown", PRED + " --strategy x", words=("--strategy", "invalid choice")),
    Case("predict detector and gt-boxes", PRED + " --detector {base}/junk.bin", words=("not allowed with",)),
    Case("predict detector missing", "predict --checkpoints {base}/junk.bin --dataset {base}/ds --detector "
         "{case}/none --out {out}", words=("--detector", "no such")),
    Case("predict detector junk", "predict --checkpoints {base}/junk.bin --dataset {base}/ds --detector "
         "{base}/junk.bin --out {out}", words=("detector checkpoint", "junk.bin")),
    Case("predict top-k zero", PRED.replace("--gt-boxes", "--detector {base}/junk.bin") + " --top-k 0",
         words=("--top-k",)),
    Case("predict min-score 2", PRED.replace("--gt-boxes", "--detector {base}/junk.bin") + " --min-score 2",
         words=("--min-score",)),
    # ---- export / --runtime onnxruntime
    Case("export checkpoint missing", "export --checkpoint {case}/none.pt --out {case}/m.onnx", words=("none.pt",)),
    Case("export checkpoint garbage", "export --checkpoint {base}/junk.bin --out {case}/m.onnx", words=("junk.bin",)),
    Case("export out not onnx", "export --checkpoint {base}/junk.bin --out {case}/m.pt", words=("--out", ".onnx")),
    Case("export out exists", "export --checkpoint {base}/junk.bin --out {case}/user/m.onnx",
         words=("exists", "--overwrite"), setup=_user_folder("user", "m.onnx"), keep=("user/m.onnx",)),
    Case("export nothing to export", "export --out {case}/m.onnx", words=("--checkpoint", "--detector")),
    Case("export detector garbage", "export --detector {base}/junk.bin --out {case}/d.onnx", words=("junk.bin",)),
    Case("export detector int8", "export --detector {base}/junk.bin --out {case}/d.onnx --int8", words=("--int8",)),
    Case("ablate dataset missing", "ablate --dataset {case}/none --out {out}", words=("--dataset", "none")),
    Case("ablate study unknown", "ablate --dataset {base}/ds --study codecs --out {out}",
         words=("--studies", "codecs")),
    Case("ablate no training split", "ablate --dataset {base}/ds --out {out}", words=("--train-split", "train_pbr")),
    Case("ablate checkpoints beyond strategy", "ablate --dataset {base}/ds --train-split test --val-split none "
         "--study codec --checkpoints {base}/junk.bin --out {out}", words=("--checkpoints", "strategy study")),
    Case("ablate network of another object", "ablate --dataset {base}/ds --train-split test --val-split none "
         "--split test --study strategy --obj-id 1 --checkpoints {case}/obj7.pt --out {out}",
         words=("--checkpoints", "object 7", "not of object 1"), setup=_other_object_checkpoint),
    Case("ablate iterations and minutes", "ablate --dataset {base}/ds --iterations 5 --minutes 2 --out {out}",
         words=("--minutes", "not allowed")),
    Case("ablate report without a plan", "ablate --dataset {base}/ds --train-split test --val-split none "
         "--report-only --out {out}", words=("--report-only", "plan.json")),
    Case("predict onnx file with torch", PRED.replace("{base}/junk.bin", "{case}/user/m.onnx"),
         words=("m.onnx", "--runtime: ", "runs with the runtime onnxruntime"), setup=_user_folder("user", "m.onnx")),
    Case("predict onnx junk", PRED.replace("{base}/junk.bin", "{case}/user/m.onnx") + " --runtime onnxruntime",
         words=("m.onnx", "onnxruntime cannot load it"), setup=_user_folder("user", "m.onnx")),
    Case("predict runtime unknown", PRED + " --runtime tensorrt", words=("--runtime", "invalid choice")),
    Case("predict min-score with the oracle", PRED + " --min-score 0.5", words=("--gt-boxes",)),
    # ---- check
    Case("check dataset missing", "check {case}/none", words=("none", "dataset folder not found")),
    Case("check split missing", "check {base}/ds --split val", words=("no split folder 'val'", "splits: test")),
    Case("check decode negative", "check {base}/ds --decode -1", words=("--decode",)),
    Case("check gt_info shorter", "check {case}/ds", code=1, words=("scene_gt_info.json", "entries"),
         extra={"ds": _gt_info_short}),
    # ---- eval
    Case("eval coords missing", EVAL + " --coords {case}/nonexistent", words=("--coords", "no such folder")),
    Case("eval results missing", EVAL.replace("{base}/m_ds-test.csv", "{case}/none.csv"), words=("not found",)),
    Case("eval results header", EVAL.replace("{base}/m_ds-test.csv", "{base}/bad_results.csv"), words=("header",)),
    Case("eval results not rotation", EVAL.replace("{base}/m_ds-test.csv", "{base}/nonrot.csv"),
         words=("'R'", "orthonormal")),
    Case("eval split up", EVAL.replace("--split test", "--split ../ds"), words=("plain name",)),
    Case("eval dataset missing", EVAL.replace("{base}/ds", "{case}/none"), words=("not found",)),
    Case("eval targets missing", EVAL + " --targets {case}/none.json", words=("none.json",)),
    Case("eval segmentation garbage", EVAL + " --segmentation {base}/garbage.json", words=("garbage.json",)),
    Case("eval incomplete prediction folder", EVAL.replace("{base}/m_ds-test.csv", "{case}/pred/m_ds-test.csv"),
         words=("incomplete", "run.json"), setup=_incomplete_pred),
    Case("eval gt_info shorter", EVAL.replace("{base}/ds", "{case}/ds"), words=("scene_gt_info.json", "entries"),
         extra={"ds": _gt_info_short}),
    Case("eval gt_info longer", EVAL.replace("{base}/ds", "{case}/ds"), words=("scene_gt_info.json", "entries"),
         extra={"ds": _gt_info_long}),
    Case("eval negative diameter", EVAL.replace("{base}/ds", "{case}/ds"), words=("diameter", "> 0"),
         extra={"ds": _models_info("diameter", -5.0)}),
    Case("eval size_x zero", EVAL.replace("{base}/ds", "{case}/ds"), words=("size_x", "> 0"),
         extra={"ds": _models_info("size_x", 0.0)}),
    Case("eval non-rigid symmetry", EVAL.replace("{base}/ds", "{case}/ds"), words=("rigid",),
         extra={"ds": _models_info("symmetries_discrete", [(2 * np.eye(4)).ravel().tolist()])}),
    Case("eval gt object without model", EVAL.replace("{base}/ds", "{case}/ds") + " --targets {case}/ds/targets1.json",
         words=("object 5", "no model"), extra={"ds": _gt_without_model}),
    Case("eval depth_scale zero", EVAL.replace("{base}/ds", "{case}/ds"), words=("depth_scale",),
         extra={"ds": _depth_scale_zero}),
    Case("eval rgb size", EVAL.replace("{base}/ds", "{case}/ds"), words=("48x36", "96x72"),
         extra={"ds": _rgb_resized}),
    Case("eval nothing matched", EVAL.replace("{base}/m_ds-test.csv", "{base}/other.csv"), code=0,
         words=("none of the 1 results",)),
    Case("eval targets inst_count -1", EVAL + " --targets {case}/t.json", words=("t.json", "inst_count", ">= 1"),
         setup=_targets(inst_count=-1)),
    Case("eval targets inst_count 0", EVAL + " --targets {case}/t.json", words=("inst_count", ">= 1"),
         setup=_targets(inst_count=0)),
    Case("eval targets unknown image", EVAL + " --targets {case}/t.json", words=("t.json", "im_id", "99"),
         setup=_targets(im_id=99)),
    Case("eval targets unknown object", EVAL + " --targets {case}/t.json", words=("obj_id", "not a model"),
         setup=_targets(obj_id=9)),
    Case("eval gt translation 1e308", EVAL.replace("{base}/ds", "{case}/ds"), words=("scene_gt.json", "cam_t_m2c",
         "10 km"), extra={"ds": _gt_far}),
    Case("eval results translation 1e308", EVAL.replace("{base}/m_ds-test.csv", "{case}/m_ds-test.csv"),
         words=("m_ds-test.csv", "field 't'", "10 km"), setup=_far_results),
    # ---- report
    Case("report folder missing", "report {case}/none", words=("not found",)),
    Case("report incomplete folder", "report {case}/pred --scores {base}/garbage.json", words=("incomplete",),
         setup=_incomplete_pred),
    Case("report samples negative", "report {case}/pred --samples -1", words=("--samples",)),
    Case("report escaping coords path", "report {case}/pred --out {out}", code=0, words=("report written",),
         setup=_complete_pred, keep=("secret.npz",), extra={"page": "not a file inside the prediction folder"}),
    Case("report foreign index", "report {case}/pred --out {case}/user", words=("refusing", "index.html"),
         setup=lambda c: (_complete_pred(c), _user_folder("user", "index.html")(c)), keep=("user/index.html",)),
    Case("report garbage scores", "report {case}/pred --scores {base}/garbage.json", words=("garbage.json",),
         setup=_complete_pred),
    # ---- demo (all rejected before synthesis)
    Case("demo foreign out", DEMO.replace("{out}", "{case}/user"), words=("not made by hccepose",),
         setup=_user_folder("user", "dataset/mine.txt", "run/mine.txt"), keep=("user/dataset/mine.txt",
                                                                              "user/run/mine.txt")),
    Case("demo fresh foreign out", DEMO.replace("{out}", "{case}/user") + " --fresh", words=("not made by hccepose",),
         setup=_user_folder("user", "mine.txt"), keep=("user/mine.txt",)),
    Case("demo minutes zero", DEMO + " --minutes 0", words=("--minutes",)),
    Case("demo iterations zero", DEMO.replace("--iterations 2", "--iterations 0"), words=("--iterations",)),
    Case("demo detector iterations zero", DEMO + " --detector-iterations 0", words=("--detector-iterations",)),
    Case("demo threads zero", DEMO + " --threads 0", words=("--threads",)),
    Case("demo minutes negative", DEMO + " --minutes -2", words=("--minutes",)),
    Case("demo width huge", DEMO + " --width 100000", words=("--width",)),
    Case("demo batch zero", DEMO + " --batch-size 0", words=("--batch-size",)),
    Case("demo unknown object", DEMO + " --object nosuch", words=("--object", "nosuch")),
    Case("demo device cuda:99", DEMO + " --device cuda:99", words=("--device",)),
    Case("demo train scenes zero", DEMO.replace("--train-scenes 1", "--train-scenes 0"), words=("--train-scenes",)),
    # ---- detector
    Case("detector no action", "detector", words=("ACTION",)),
    Case("detector train dataset missing", "detector train --dataset {case}/none --out {out}", words=("none",)),
    Case("detector train obj-ids 99", "detector train --dataset {base}/ds --split test --obj-ids 99 --out {out}",
         words=("--obj-ids: [99]",)),
    Case("detector train iterations zero", "detector train --dataset {base}/ds --iterations 0 --out {out}",
         words=("--iterations", ">= 1")),
    Case("detector predict junk checkpoint", "detector predict --dataset {base}/ds --split test --checkpoint "
         "{base}/junk.bin --out {out}/d.json", words=("detector checkpoint", "junk.bin")),
    Case("detector predict min-score", "detector predict --dataset {base}/ds --split test --checkpoint "
         "{base}/junk.bin --min-score 2 --out {out}/d.json", words=("--min-score", "[0, 1]")),
    Case("detector eval detections missing", "detector eval --dataset {base}/ds --split test --detections "
         "{case}/none.json", words=("no such file",)),
    Case("detector eval plain coco, no map", "detector eval --dataset {base}/ds --split test --detections "
         "{case}/coco.json", words=("--image-map",), setup=lambda c: (c / "coco.json").write_text(
             '[{"image_id": 1, "category_id": 1, "bbox": [0, 0, 5, 5], "score": 0.5}]')),
    # ---- synth-merge
    Case("synth-merge shard spec", "synth-merge 1/2 --out {out}", words=("shard folder not found", "1/2")),
    Case("synth-merge missing shard", "synth-merge {case}/none/shard-1-of-2 --out {out}",
         words=("shard folder not found", "shard-1-of-2")),
    Case("synth-merge not a shard", "synth-merge {case}/plain --out {out}", words=("not a finished shard",
                                                                                     "shard.json"),
         setup=_user_folder("plain", "mine.txt"), keep=("plain/mine.txt",)),
    # ---- score
    Case("score dataset missing", SCORE.replace("{base}/ds", "{case}/none"), words=("--dataset", "not a folder")),
    Case("score split missing", SCORE + " --split val", words=("--split", "no split folder")),
    Case("score out inside the dataset", SCORE.replace("{out}", "{base}/ds/preds"), words=("--out",)),
    Case("score junk detector", SCORE, words=("junk.bin",)),
    Case("score threads text", SCORE + " --threads many", words=("--threads",)),
    # ---- track
    Case("track video not a video", TRACK + " --video {case}/v.mp4 --camera {case}/k.json",
         words=("--video", "not a video"), setup=_track_files),
    Case("track video missing", TRACK + " --video {case}/none.mp4 --camera {case}/k.json",
         words=("--video", "no such file"), setup=_track_files),
    Case("track camera 2x2", TRACK + " --frames {case}/frames --camera {case}/k22.json",
         words=("--camera", "3 x 3", "(2, 2)"), setup=_track_files),
    # ---- warmup
    Case("warmup unknown part", "warmup --parts pnp,gpu", words=("--parts", "render,pnp,rgbd")),
    # ---- the command itself
    Case("no command", "", words=()),
    Case("unknown command", "nosuch", words=("invalid choice",)),
]


def _snapshot(root: Path, skip: Path | None) -> dict[str, tuple[int, int]]:
    out = {}
    for p in root.rglob("*"):
        if p.is_file() and not (skip is not None and (p == skip or skip in p.parents)):
            st_ = p.stat()
            out[str(p.relative_to(root))] = (st_.st_size, st_.st_mtime_ns)
    return out


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input_catalogue(case: Case, base: Path, capsys, caplog, monkeypatch):
    monkeypatch.delenv("HCCEPOSE_DEBUG", raising=False)
    case_dir = base / ("case_" + "".join(ch if ch.isalnum() else "_" for ch in case.name))
    if case_dir.exists():
        shutil.rmtree(case_dir)
    case_dir.mkdir()
    if "ds" in case.extra:
        _copy_ds(base, case_dir, case.extra["ds"])
    if case.setup is not None:
        case.setup(case_dir)
    out = case_dir / "out"
    argv = case.argv.format(base=base, case=case_dir, out=out).split()
    before = _snapshot(base, out)
    caplog.set_level(logging.INFO)
    code = cli.main(argv)
    captured = capsys.readouterr()
    text = captured.err + captured.out + caplog.text
    assert code == case.code, text
    for word in case.words:
        assert word in text, f"{word!r} not in {text!r}"
    if code == 2 and argv and argv[0] in cli.COMMANDS and "usage:" not in captured.err:
        lines = [ln for ln in captured.err.splitlines() if ln.startswith(f"hccepose {argv[0]}: error: ")]
        assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    after = _snapshot(base, out)
    assert after == before, {k: (before.get(k), after.get(k)) for k in set(before) | set(after)
                             if before.get(k) != after.get(k)}
    for keep in case.keep:
        assert (case_dir / keep).is_file()
    if "page" in case.extra:
        assert case.extra["page"] in (out / "index.html").read_text()


def test_catalogue_size_and_coverage():
    assert len(CASES) >= 60
    commands = {c.argv.split()[0] for c in CASES if c.argv}
    assert set(cli.COMMANDS) <= commands


def test_debug_keeps_the_traceback(base, monkeypatch):
    monkeypatch.setenv("HCCEPOSE_DEBUG", "1")
    with pytest.raises(ValueError, match="plain name"):
        cli.main(["predict", "--checkpoints", str(base / "junk.bin"), "--dataset", str(base / "ds"), "--gt-boxes",
                  "--out", str(base / "dbg"), "--method", "../x"])


def test_keyboard_interrupt_exits_130(monkeypatch, capsys):
    import hccepose.cli.models as models

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(models, "run", interrupted)
    assert cli.main(["models", "--list-builtin"]) == 130
    assert "Traceback" not in capsys.readouterr().err


def test_cuda_unavailable_names_the_argument(base, monkeypatch, capsys):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    code = cli.main(["predict", "--checkpoints", str(base / "junk.bin"), "--dataset", str(base / "ds"),
                     "--gt-boxes", "--out", str(base / "cuda_out"), "--device", "cuda"])
    err = capsys.readouterr().err
    assert code == 2 and "--device: cuda: CUDA is not available" in err


# ------------------------------------------------------------------------------------------------ safe outputs


def test_atomic_write_leaves_old_file_when_the_writer_fails(tmp_path):
    target = tmp_path / "scores.json"
    atomic_write_text(target, "old")

    def failing(tmp: Path) -> None:
        tmp.write_text("half")
        raise RuntimeError("killed")

    from hccepose.core.io import atomic_write

    with pytest.raises(RuntimeError):
        atomic_write(target, failing)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scores.json"]  # no temporary left


def test_write_scores_is_atomic(tmp_path, monkeypatch):
    """A crash while serialising leaves the previous scores.json whole (the old code left a 0-byte file)."""
    from hccepose.evaluate.api import write_scores

    path = tmp_path / "scores.json"
    write_scores(path, {"bop19": {"AR": 0.5}})
    with pytest.raises(TypeError):
        write_scores(path, {"bop19": {"AR": object()}})
    assert json.loads(path.read_text()) == {"bop19": {"AR": 0.5}}


def test_repeated_predict_folder_removes_only_its_own_files(tmp_path):
    from hccepose.inference.predict import PredictionWriter

    pred = tmp_path / "pred"
    writer = PredictionWriter(pred, csv_name="a_ds-test.csv")
    writer.finish("a_ds-test.csv", {"method": "a"})
    (pred / "coords").mkdir(exist_ok=True)
    (pred / "coords" / "old.npz").write_bytes(b"old")
    (pred / "notes.txt").write_text("mine")
    assert json.loads((pred / "run.json").read_text())["complete"] is True
    PredictionWriter(pred, csv_name="b_ds-test.csv")  # a second run, another method
    names = sorted(p.name for p in pred.iterdir())
    assert names == [OWNED_MARKER, "notes.txt"]  # the old CSV, run.json, coords/ gone; the user's note kept
    with pytest.raises(ValueError, match="incomplete"):
        check_complete(pred, "eval")


def test_predict_refuses_a_foreign_folder_with_its_file_names(tmp_path):
    from hccepose.inference.predict import PredictionWriter

    (tmp_path / "run.json").write_text("{}")
    with pytest.raises(FileExistsError, match="run.json"):
        PredictionWriter(tmp_path, csv_name="a_ds-test.csv")
    assert (tmp_path / "run.json").read_text() == "{}"


def test_synth_overwrite_removes_its_own_split(tmp_path):
    from hccepose.synth.generate import SynthConfig, generate_split

    cfg = dict(out=tmp_path / "ds", split="test", scenes=1, images_per_scene=1, objects=("block",), width=64,
               height=48, distractors=0, targets_per_scene=(1, 1), progress=False)
    generate_split(SynthConfig(**cfg))
    scene = tmp_path / "ds" / "test" / "000000"
    (scene / "scene_gt.json").write_text("stale")
    (tmp_path / "ds" / "test" / "mine.txt").write_text("x")  # the user's file: not synth's to remove
    generate_split(SynthConfig(**cfg, overwrite=True))
    assert (tmp_path / "ds" / "test" / "mine.txt").read_text() == "x"
    assert json.loads((scene / "scene_gt.json").read_text())  # synth's own scene rewritten
    assert (tmp_path / "ds" / "test" / OWNED_MARKER).is_file()


def test_demo_removes_only_owned_folders(tmp_path):
    from hccepose.core.io import remove_owned

    mine = mark_owned(tmp_path / "mine", "hccepose demo")
    atomic_write_text(mine / "x", "x")  # registered in the marker's manifest
    assert remove_owned(mine, "demo") and not mine.exists()
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "y").write_text("y")
    with pytest.raises(FileExistsError, match="not made by hccepose"):
        remove_owned(theirs, "demo")
    assert (theirs / "y").is_file()


def test_models_dir_marker_replaces_its_own_files(tmp_path):
    save_models_dir(tmp_path / "models", {3: coloured_box()})
    save_models_dir(tmp_path / "models", {4: coloured_box()})
    names = sorted(p.name for p in (tmp_path / "models").iterdir())
    assert names == [OWNED_MARKER, "models_info.json", "obj_000004.ply"]


def test_report_path_guard():
    from hccepose.report.page import inside

    root = Path(tempfile.gettempdir())
    assert inside(root, "coords/a.npz") == root / "coords" / "a.npz"
    for bad in ("../x.npz", "/etc/passwd", "coords/../../x", "", None, 3):
        assert inside(root, bad) is None


def test_estimator_refuses_an_image_without_pixels():
    from hccepose.inference.poses import check_image

    for shape in ((0, 0, 3), (0, 5, 3), (4, 0)):
        with pytest.raises(ValueError, match="at least one pixel"):
            check_image(np.zeros(shape, np.uint8))
    assert check_image(np.zeros((1, 1), np.uint8)).shape == (1, 1, 3)


def test_translation_bound_is_ten_km():
    from hccepose.core.geometry import MAX_TRANSLATION_MM, translation_problem

    assert MAX_TRANSLATION_MM == 1e7
    assert translation_problem(np.array([0.0, 0.0, 1e7])) is None
    assert "10 km" in translation_problem(np.array([0.0, -1.0000001e7, 1.0]))
    assert "NaN" in translation_problem(np.array([0.0, np.nan, 1.0]))


def test_gt_boxes_refuse_short_gt_info(base, tmp_path):
    """predict's oracle boxes used to zip scene_gt with a shorter scene_gt_info and drop boxes silently."""
    from hccepose.bop import BopDataset
    from hccepose.detect.boxes import GTBoxes

    _copy_ds(base, tmp_path, _gt_info_short)
    boxes = GTBoxes(BopDataset(tmp_path / "ds").split("test"))
    with pytest.raises(BopFormatError, match="entries but scene_gt.json has"):
        boxes.detections(0, 0)


def test_catalogue_runs_fast(base, capsys):
    """The bad-input table runs in well under a minute (the cases are rejected before any real work)."""
    start = time.perf_counter()
    for case in CASES[:10]:
        cli.main(case.argv.format(base=base, case=base / "speed", out=base / "speed" / "out").split())
    capsys.readouterr()
    assert time.perf_counter() - start < 20


# ------------------------------------------------------------------------------------------------ fuzzing

FUZZ = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
_scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
                     st.text(max_size=5))
_json = st.recursive(_scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=4), inner, max_size=4)),
                     max_leaves=12)
_num = st.one_of(st.integers(-10**20, 10**20), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=3),
                 st.none())
_vec = lambda n: st.one_of(st.lists(_num, min_size=n, max_size=n), st.lists(st.floats(-1e3, 1e3), min_size=n,  # noqa: E731
                                                                             max_size=n), _json)
_key = st.one_of(st.integers(-3, 10**6).map(str), st.text(max_size=3))
_gt_entry = st.fixed_dictionaries({"obj_id": _num, "cam_R_m2c": _vec(9), "cam_t_m2c": _vec(3)})
_gt_info_entry = st.fixed_dictionaries({k: _num for k in ("px_count_all", "px_count_valid", "px_count_visib",
                                                          "visib_fract")} | {"bbox_obj": _vec(4),
                                                                             "bbox_visib": _vec(4)})
_camera_entry = st.fixed_dictionaries({"cam_K": _vec(9)}, optional={"depth_scale": _num, "width": _num,
                                                                    "height": _num, "cam_R_w2c": _vec(9),
                                                                    "cam_t_w2c": _vec(3)})
_model_entry = st.fixed_dictionaries({k: _num for k in ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y",
                                                        "size_z")},
                                     optional={"symmetries_discrete": st.lists(_vec(16), max_size=2),
                                               "symmetries_continuous": st.lists(st.fixed_dictionaries(
                                                   {"axis": _vec(3), "offset": _vec(3)}), max_size=2)})
_target = st.fixed_dictionaries({k: _num for k in ("scene_id", "im_id", "obj_id", "inst_count")})
_detection = st.fixed_dictionaries({"scene_id": _num, "image_id": _num, "category_id": _num, "score": _num,
                                    "bbox": _vec(4)}, optional={"time": _num, "segmentation": _json})


def _per_image(entry):
    return st.one_of(st.dictionaries(_key, st.one_of(st.lists(entry, max_size=3), _json), max_size=3), _json)


def _parses_or_format_error(reader, text: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "f.json"
        path.write_text(text, encoding="utf-8")
        try:
            reader(path)
        except (BopFormatError, ValueError):
            pass


def _dumps(data) -> str:
    return json.dumps(data, allow_nan=True)


@FUZZ
@given(st.one_of(_per_image(_gt_entry), _json))
def test_fuzz_scene_gt(data):
    _parses_or_format_error(load_scene_gt, _dumps(data))


@FUZZ
@given(st.one_of(_per_image(_gt_info_entry), _json))
def test_fuzz_scene_gt_info(data):
    _parses_or_format_error(load_scene_gt_info, _dumps(data))


@FUZZ
@given(st.one_of(st.dictionaries(_key, st.one_of(_camera_entry, _json), max_size=3), _json))
def test_fuzz_scene_camera(data):
    _parses_or_format_error(load_scene_camera, _dumps(data))


@FUZZ
@given(st.one_of(st.dictionaries(_key, st.one_of(_model_entry, _json), max_size=3), _json))
def test_fuzz_models_info(data):
    _parses_or_format_error(load_models_info, _dumps(data))


@FUZZ
@given(st.one_of(st.lists(st.one_of(_target, _json), max_size=4), _json))
def test_fuzz_test_targets(data):
    _parses_or_format_error(load_test_targets, _dumps(data))


@FUZZ
@given(st.one_of(st.lists(st.one_of(_detection, _json), max_size=4), _json))
def test_fuzz_detections(data):
    _parses_or_format_error(load_detections, _dumps(data))


@FUZZ
@given(st.text(max_size=200))
def test_fuzz_raw_text_json_readers(text):
    for reader in (load_scene_gt, load_scene_gt_info, load_scene_camera, load_models_info, load_test_targets,
                   load_detections):
        _parses_or_format_error(reader, text)


_field = st.one_of(st.text(alphabet="0123456789.-e naif", max_size=12), st.integers().map(str),
                   st.floats(allow_nan=True, allow_infinity=True).map(repr))
_rotation_field = st.one_of(_field, st.just("1 0 0 0 1 0 0 0 1"), st.lists(st.floats(-2, 2), min_size=9,
                                                                            max_size=9).map(
    lambda v: " ".join(map(repr, v))))
_row = st.tuples(_field, _field, _field, _field, _rotation_field, st.one_of(_field, st.just("0 0 500")), _field) \
    .map(",".join)


@FUZZ
@given(st.lists(st.one_of(_row, st.text(max_size=30)), max_size=5), st.booleans())
def test_fuzz_results_csv(rows, header):
    text = ("scene_id,im_id,obj_id,score,R,t,time\n" if header else "") + "\n".join(rows)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "m_ds-test.csv"
        path.write_text(text, encoding="utf-8")
        try:
            results = load_results_csv(path)
        except (BopFormatError, ValueError):
            return
    for r in results:  # what parses is valid
        assert np.isfinite(r.R).all() and abs(np.linalg.det(r.R) - 1) < 1e-3 and math.isfinite(r.time)


def test_fuzz_helpers_accept_valid_files(tmp_path):
    """The fuzz oracles are not vacuous: valid files parse."""
    from hccepose.bop import save_scene_gt

    save_scene_gt(tmp_path / "gt.json", {0: [GTInstance(1, np.eye(3), np.zeros(3))]})
    assert load_scene_gt(tmp_path / "gt.json")[0][0].obj_id == 1


@FUZZ
@given(st.integers(min_value=10**309, max_value=10**400))
def test_fuzz_huge_integers_are_format_errors(n):
    """A JSON integer beyond float range used to escape as OverflowError."""
    _parses_or_format_error(load_models_info, json.dumps({"1": {"diameter": n, "min_x": 0, "min_y": 0, "min_z": 0,
                                                               "size_x": 1, "size_y": 1, "size_z": 1}}))
    _parses_or_format_error(load_scene_gt, json.dumps({"0": [{"obj_id": 1, "cam_R_m2c": [n] * 9,
                                                             "cam_t_m2c": [0, 0, 1]}]}))
