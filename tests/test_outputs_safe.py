"""Nothing of the user's is removed or overwritten (the owner marker's manifest), no command writes onto its
inputs, and a split hccepose started and did not finish is refused with the command that completes it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from tiny import tiny_dataset

from hccepose import cli
from hccepose.core.errors import IncompleteSplitError
from hccepose.core.io import (
    OWNED_MARKER,
    atomic_write_text,
    check_split_complete,
    claim_output_folder,
    mark_owned,
    read_owner,
    remove_owned,
)


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    """A dataset root made by ``hccepose synth`` (test split, one scene) with a user's own file in it."""
    root = tmp_path_factory.mktemp("safe") / "ds"
    code = cli.main(["synth", "--objects", "block", "--split", "test", "--scenes", "1", "--images-per-scene", "1",
                     "--width", "64", "--height", "48", "--distractors", "0", "--no-progress", "--out", str(root)])
    assert code == 0
    (root / "my_notes.txt").write_text("mine")
    return root


# ------------------------------------------------------------------------------------------------ the manifest


def test_remove_owned_removes_only_the_manifest(tmp_path):
    out = mark_owned(tmp_path / "out", "hccepose demo")
    atomic_write_text(out / "a.json", "{}")
    atomic_write_text(out / "sub" / "deep" / "b.txt", "b")  # registers "sub" (the entry below the marked folder)
    (out / "user.txt").write_text("u")  # not through core.io: the user's
    assert read_owner(out)["files"] == ["a.json", "sub"] and read_owner(out)["created"] is True
    assert remove_owned(out, "t", made_by="hccepose demo")
    assert sorted(p.name for p in out.iterdir()) == [OWNED_MARKER, "user.txt"]  # folder kept: the user's file
    assert read_owner(out)["files"] == []
    (out / "user.txt").unlink()
    assert remove_owned(out, "t") and not out.exists()  # now empty and hccepose made it: gone


def test_remove_owned_never_removes_a_folder_it_did_not_create(tmp_path):
    user = tmp_path / "user"
    user.mkdir()
    (user / "keep.txt").write_text("k")
    mark_owned(user, "hccepose predict", files=["run.json"])
    atomic_write_text(user / "run.json", "{}")
    assert read_owner(user)["created"] is False
    remove_owned(user, "t")
    assert sorted(p.name for p in user.iterdir()) == [OWNED_MARKER, "keep.txt"]
    empty = tmp_path / "empty_user"
    empty.mkdir()
    (empty / "x").write_text("x")
    mark_owned(empty, "hccepose demo")
    (empty / "x").unlink()
    remove_owned(empty, "t")
    assert empty.is_dir()  # it was not empty when marked: the user's folder stays


def test_remove_owned_refuses_another_command_and_an_old_marker(tmp_path):
    out = mark_owned(tmp_path / "o", "hccepose synth")
    with pytest.raises(FileExistsError, match="made by 'hccepose synth', not by 'hccepose demo'"):
        remove_owned(out, "demo (fresh)", made_by="hccepose demo")
    old = tmp_path / "old"
    old.mkdir()
    (old / OWNED_MARKER).write_text(json.dumps({"made_by": "hccepose demo"}))
    (old / "x").write_text("x")
    with pytest.raises(FileExistsError, match="without the list"):
        remove_owned(old, "demo")
    assert (old / "x").is_file()


def test_claim_output_folder_marks_only_folders_it_creates(tmp_path):
    user = tmp_path / "user"
    user.mkdir()
    (user / "photo.png").write_bytes(b"p")
    with pytest.raises(FileExistsError, match="photo.png"):
        claim_output_folder(user, "hccepose report", "report")
    assert not (user / OWNED_MARKER).exists()
    new = claim_output_folder(tmp_path / "new", "hccepose report", "report")
    atomic_write_text(new / "index.html", "old")
    atomic_write_text(new / "old.png", "x")
    claim_output_folder(new, "hccepose report", "report")  # a rerun: its own files go, then written again
    assert sorted(p.name for p in new.iterdir()) == [OWNED_MARKER]


# ------------------------------------------------------------------------------------------------ the CLI cases


def _refused(argv: list[str], capsys, *words: str) -> None:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, err


def test_demo_and_ablate_fresh_leave_a_synth_dataset_alone(synth_root, capsys):
    before = _tree(synth_root)
    _refused(["demo", "--fresh", "--out", str(synth_root), "--device", "cpu"], capsys, "hccepose synth")
    _refused(["demo", "--out", str(synth_root), "--device", "cpu"], capsys, "hccepose synth")
    _refused(["ablate", "--study", "strategy", "--dataset", str(synth_root), "--split", "test", "--obj-id", "1",
              "--fresh", "--out", str(synth_root), "--device", "cpu"], capsys, "--out", "input dataset")
    _refused(["ablate", "--study", "strategy", "--dataset", str(synth_root), "--split", "test", "--obj-id", "1",
              "--out", str(synth_root / "abl"), "--device", "cpu"], capsys, "--out", "inside the input dataset")
    assert _tree(synth_root) == before


def test_predict_into_a_user_folder_then_demo_fresh_keeps_the_users_files(synth_root, tmp_path, capsys):
    user = tmp_path / "U"
    user.mkdir()
    (user / "thesis.tex").write_text("mine")
    mark_owned(user, "hccepose predict", files=["run.json"])  # what predict --out U leaves
    _refused(["demo", "--fresh", "--out", str(user), "--device", "cpu"], capsys, "hccepose predict")
    assert (user / "thesis.tex").read_text() == "mine"


def test_predict_and_report_refuse_an_output_inside_the_dataset(synth_root, tmp_path, capsys):
    before = _tree(synth_root)
    ckpt = tmp_path / "net.pt"
    ckpt.write_bytes(b"x")
    _refused(["predict", "--dataset", str(synth_root), "--split", "test", "--gt-boxes", "--checkpoints", str(ckpt),
              "--device", "cpu", "--out", str(synth_root / "pred")], capsys, "--out", "inside the input dataset")
    _refused(["predict", "--dataset", str(synth_root), "--split", "test", "--gt-boxes", "--checkpoints", str(ckpt),
              "--device", "cpu", "--out", str(synth_root)], capsys, "--out", "input dataset")
    assert _tree(synth_root) == before


def test_synth_overwrite_keeps_a_users_file_in_the_split(tmp_path):
    from hccepose.synth.generate import SynthConfig, generate_split

    cfg = dict(out=tmp_path / "ds", split="val", scenes=2, images_per_scene=1, objects=("block",), width=48,
               height=40, distractors=0, progress=False)
    generate_split(SynthConfig(**cfg))
    (tmp_path / "ds" / "val" / "labels.csv").write_text("mine")
    generate_split(SynthConfig(**{**cfg, "scenes": 1}, overwrite=True))
    names = sorted(p.name for p in (tmp_path / "ds" / "val").iterdir())
    assert names == [OWNED_MARKER, "000000", "labels.csv", "synth.json"]  # the old second scene gone, the user's kept


# ------------------------------------------------------------------------------------------------ complete splits


def test_interrupted_synth_is_refused_with_the_completing_command(tmp_path, monkeypatch, capsys):
    from hccepose.synth import scene_writer

    root = tmp_path / "ds"
    argv = ["synth", "--objects", "block", "--split", "test", "--scenes", "2", "--images-per-scene", "1",
            "--width", "48", "--height", "40", "--distractors", "0", "--seed", "3", "--no-progress",
            "--out", str(root)]
    assert cli.main(argv) == 0
    assert (root / "test_targets_bop19.json").is_file()
    real = scene_writer.write_scene

    def dies_on_the_second(ctx, sid, **kw):  # noqa: ANN001, ANN202
        if sid == 1:
            raise KeyboardInterrupt
        return real(ctx, sid, **kw)

    monkeypatch.setattr(scene_writer, "write_scene", dies_on_the_second)
    assert cli.main([*argv, "--overwrite"]) == 130
    monkeypatch.setattr(scene_writer, "write_scene", real)
    capsys.readouterr()
    assert not (root / "test_targets_bop19.json").exists()  # the stale targets went first
    with pytest.raises(IncompleteSplitError) as info:
        check_split_complete(root / "test")
    assert info.value.settings["seed"] == 3 and info.value.settings["overwrite"] is True
    for cmd in (["eval", "--dataset", str(root), "--split", "test", "--results", str(tmp_path / "x.csv"),
                 "--out", str(tmp_path / "s.json")],
                ["train", "--dataset", str(root), "--split", "test", "--obj-id", "1", "--iterations", "1",
                 "--out", str(tmp_path / "run")]):
        assert cli.main(cmd) == 2
        err = capsys.readouterr().err
        assert "split 'test'" in err and "incomplete" in err, err
        assert f"complete it with: hccepose synth --out {root}" in err and "--seed 3" in err, err
        assert "--overwrite" in err and "--split test" in err, err
    assert cli.main(["check", str(root)]) != 0  # check lists it among the problems
    assert "incomplete" in capsys.readouterr().out
    assert cli.main([*argv, "--overwrite"]) == 0  # the command the message gives completes the split
    check_split_complete(root / "test")


def test_old_and_foreign_splits_still_load(tmp_path):
    from hccepose.bop import BopDataset

    root = tiny_dataset(tmp_path / "ds", {"train_pbr": 1}, images_per_scene=1, width=48, height=40, distractors=0)
    split = root / "train_pbr"
    owner = read_owner(split)
    (split / OWNED_MARKER).write_text(json.dumps({"made_by": "hccepose synth", "what": "split"}))  # older version
    (split / "synth.json").unlink()
    assert BopDataset(root).split("train_pbr").scene_ids == [0]
    (split / OWNED_MARKER).unlink()  # a BOP dataset: never written by us
    assert BopDataset(root).split("train_pbr").scene_ids == [0]
    (split / OWNED_MARKER).write_text(json.dumps(owner))  # ours, and its record missing: refused
    with pytest.raises(IncompleteSplitError, match="train_pbr"):
        BopDataset(root).split("train_pbr")
    shutil.rmtree(root)
