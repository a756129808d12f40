"""synth --shard K/N and synth-merge: disjoint scene ranges, two shards merged byte-identical to one run (raster
path), and clear errors with nothing written on bad shard specs or shards that do not belong together."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from hccepose.bop.models_dir import save_models_dir
from hccepose.cli import main as cli_main
from hccepose.core.errors import ConfigError
from hccepose.core.io import OWNED_MARKER
from hccepose.mesh import Mesh
from hccepose.synth import SynthConfig, generate_split
from hccepose.synth.merge import merge_shards
from hccepose.synth.shards import ShardSpec, parse_shard


def _models(folder: Path, size: float = 40.0) -> Path:
    box = trimesh.creation.box((size, 30.0, 20.0))
    v = np.asarray(box.vertices)
    colours = ((v - v.min(0)) / np.ptp(v, 0) * 255).astype(np.uint8)
    save_models_dir(folder, {1: Mesh(v, box.faces, vertex_colors=colours)})
    return folder


def _cfg(models: Path, out: Path, **kw) -> SynthConfig:
    base = dict(out=out, models_dir=models, split="test", scenes=3, images_per_scene=1, seed=5, width=64, height=48,
                targets_per_scene=(1, 2), distractors=1, supersample=1, progress=False)
    base.update(kw)
    return SynthConfig(**base)


def _tree(root: Path) -> dict[str, bytes]:
    """Every file under root, owner markers aside (they hold bookkeeping: what each run wrote, not data)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != OWNED_MARKER}


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> Path:
    return _models(tmp_path_factory.mktemp("src") / "models")


def test_shard_ranges_are_disjoint_and_cover_the_scenes():
    for n in (1, 2, 3, 7):
        ranges = [ShardSpec(k, n).scene_range(10, 7) for k in range(1, n + 1)]
        assert ranges[0][0] == 10 and ranges[-1][1] == 17
        assert all(a[1] == b[0] for a, b in zip(ranges, ranges[1:]))
        assert all(hi > lo for lo, hi in ranges)
    assert ShardSpec(2, 3).scene_range(0, 7) == (2, 4)


@pytest.mark.parametrize("text", ["3/2", "0/0", "a/b", "1/0", "0/2", "1/4", "2"])
def test_bad_shard_specs_name_the_setting(models, tmp_path, text):
    with pytest.raises(ConfigError) as e:
        _cfg(models, tmp_path / "x", shard=text)
    assert e.value.field == "shard"
    assert not (tmp_path / "x").exists()
    assert parse_shard("2/3", 3) == ShardSpec(2, 3)


def test_two_shards_merged_equal_one_run_byte_for_byte(models, tmp_path):
    generate_split(_cfg(models, tmp_path / "one"))
    for k in (1, 2):
        generate_split(_cfg(models, tmp_path / "sh", shard=f"{k}/2"))
    assert sorted(p.name for p in (tmp_path / "sh" / "shard-1-of-2" / "test").iterdir() if p.is_dir()) == ["000000"]
    assert cli_main(["synth-merge", str(tmp_path / "sh"), "--out", str(tmp_path / "merged")]) == 0
    one, merged = _tree(tmp_path / "one"), _tree(tmp_path / "merged")
    assert one.keys() == merged.keys()
    assert "test_targets_bop19.json" in one and "test/000002/scene_gt_info.json" in one
    assert [k for k in one if one[k] != merged[k]] == []
    # merging again into the same split refuses and leaves the split as it was
    with pytest.raises(ConfigError, match="exists"):
        merge_shards([tmp_path / "sh" / "shard-1-of-2", tmp_path / "sh" / "shard-2-of-2"], tmp_path / "merged")
    assert _tree(tmp_path / "merged") == merged


def test_shards_that_do_not_belong_together_are_refused_and_nothing_is_written(models, tmp_path):
    generate_split(_cfg(models, tmp_path / "a", shard="1/2"))
    generate_split(_cfg(models, tmp_path / "b", shard="2/2", seed=6))  # another dataset
    other = _models(tmp_path / "other" / "models", size=50.0)
    generate_split(_cfg(other, tmp_path / "c", shard="2/2"))  # another object set
    generate_split(_cfg(models, tmp_path / "d", shard="1/3"))  # scenes 0..0 of a 3-way split
    a1 = tmp_path / "a" / "shard-1-of-2"
    cases = [([a1, tmp_path / "b" / "shard-2-of-2"], "different datasets"),
             ([a1, tmp_path / "c" / "shard-2-of-2"], "object sets"),
             ([a1, tmp_path / "d" / "shard-1-of-3"], "shard of"),
             ([a1, a1], "overlap"),
             ([a1], "not given"),
             ([tmp_path / "a"], "not a finished shard")]
    for shards, message in cases:
        with pytest.raises(ConfigError, match=message):
            merge_shards(shards, tmp_path / "out")
        assert not (tmp_path / "out" / "test").exists()
    assert cli_main(["synth-merge", str(a1), str(tmp_path / "b" / "shard-2-of-2"), "--out",
                     str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out" / "test").exists()
