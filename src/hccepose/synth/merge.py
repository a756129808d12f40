"""``synth-merge``: the finished shards of one split (:mod:`hccepose.synth.shards`) joined into one split. The
shards must come from one set of settings and one object set, with scene ranges that do not overlap; the split is
built in a temporary folder beside its place and renamed into it, so a failed merge leaves nothing half written."""

from __future__ import annotations

import filecmp
import json
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

from hccepose.bop import TestTarget, load_test_targets, save_test_targets
from hccepose.core.errors import ConfigError, MissingPathError
from hccepose.core.io import OWNED_MARKER, atomic_write_json, check_plain_name, mark_owned
from hccepose.synth.generate import MADE_BY
from hccepose.synth.shards import SHARD_RECORD


@dataclass
class _Shard:
    folder: Path
    record: dict
    split_dir: Path
    scenes: tuple[int, int]


def _read_shard(folder: Path, split: str | None) -> _Shard:
    path = folder / SHARD_RECORD
    if not folder.is_dir():
        raise MissingPathError(f"shard folder not found: {folder}", field="shards")
    if not path.is_file():
        raise ConfigError(f"{folder} is not a finished shard (no {SHARD_RECORD}: the sharded synth run that writes "
                          f"it last was interrupted, is still running, or this is no shard folder)", field="shards")
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
        k, n = (int(v) for v in record["shard"])
        lo, hi = (int(v) for v in record["scenes"])
        name = str(record["split"])
        settings = dict(record["settings"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{path}: not a shard record ({exc})", field="shards") from None
    if record.get("complete") is not True or not (1 <= k <= n and lo < hi):
        raise ConfigError(f"{path}: not a complete shard record", field="shards")
    if split is not None and name != split:
        raise ConfigError(f"{folder} holds split {name!r}, not {split!r}", field="split")
    split_dir = folder / name
    missing = [f"{s:06d}" for s in range(lo, hi) if not (split_dir / f"{s:06d}" / "scene_gt.json").is_file()]
    if missing:
        raise ConfigError(f"{split_dir}: scene folder(s) {', '.join(missing[:5])} missing or incomplete",
                          field="shards")
    return _Shard(folder, {**record, "settings": settings}, split_dir, (lo, hi))


def _same_tree(a: Path, b: Path) -> bool:
    """Two folders with the same files, byte for byte (owner markers aside)."""
    cmp = filecmp.dircmp(a, b, ignore=[OWNED_MARKER])
    if cmp.left_only or cmp.right_only or cmp.funny_files:
        return False
    _, mismatch, errors = filecmp.cmpfiles(a, b, cmp.common_files, shallow=False)
    return not mismatch and not errors and all(_same_tree(a / d, b / d) for d in cmp.common_dirs)


def _check_compatible(shards: list[_Shard]) -> None:
    first = shards[0]
    for s in shards[1:]:
        if s.record["settings"] != first.record["settings"]:
            diff = sorted(k for k in set(s.record["settings"]) | set(first.record["settings"])
                          if s.record["settings"].get(k) != first.record["settings"].get(k))
            raise ConfigError(f"{s.folder} and {first.folder} are shards of different datasets (settings "
                              f"{', '.join(diff)} differ)", field="shards")
        if s.record["shard"][1] != first.record["shard"][1]:
            raise ConfigError(f"{s.folder} is a shard of {s.record['shard'][1]}, {first.folder} of "
                              f"{first.record['shard'][1]}: shards of different runs", field="shards")
        for name in ("models", "models_eval"):
            if (s.folder / name).is_dir() != (first.folder / name).is_dir() or (
                    (s.folder / name).is_dir() and not _same_tree(s.folder / name, first.folder / name)):
                raise ConfigError(f"{s.folder / name} differs from {first.folder / name}: shards of different "
                                  f"object sets", field="shards")
        if not filecmp.cmp(s.folder / "camera.json", first.folder / "camera.json", shallow=False):
            raise ConfigError(f"{s.folder / 'camera.json'} differs from {first.folder / 'camera.json'}",
                              field="shards")
    ordered = sorted(shards, key=lambda s: s.scenes)
    for a, b in zip(ordered, ordered[1:]):
        if b.scenes[0] < a.scenes[1]:
            raise ConfigError(f"{a.folder} (scenes {a.scenes[0]}..{a.scenes[1] - 1}) and {b.folder} (scenes "
                              f"{b.scenes[0]}..{b.scenes[1] - 1}) overlap: give each shard once", field="shards")


@dataclass
class MergeSummary:
    """What :func:`merge_shards` wrote."""

    out: str
    split: str
    shards: int
    scenes: int
    images: int
    missing_shards: list[int]

    def as_dict(self) -> dict:
        return asdict(self)


def merge_shards(shard_dirs: list[str | Path], out: str | Path, split: str | None = None,
                 allow_missing: bool = False) -> MergeSummary:
    """Join finished shard folders into the split ``out/SPLIT`` (scene folders, test targets, models/,
    models_eval/, camera.json). ``split`` (default: the shards' split) must match theirs. Shards missing from
    1..N are an error unless ``allow_missing``. The split folder must not exist yet; it is built beside
    itself in a temporary folder and renamed into place."""
    if not shard_dirs:
        raise ConfigError("give at least one shard folder", field="shards")
    if split is not None:
        check_plain_name(split, "split")
    shards = [_read_shard(Path(d), split) for d in shard_dirs]
    split = split or shards[0].record["split"]
    _check_compatible(shards)
    shards.sort(key=lambda s: s.scenes)
    count = shards[0].record["shard"][1]
    missing = sorted(set(range(1, count + 1)) - {s.record["shard"][0] for s in shards})
    if missing and not allow_missing:
        raise ConfigError(f"shard(s) {', '.join(map(str, missing))} of {count} not given (merge them all, or allow "
                          f"missing shards)", field="shards")
    out = Path(out)
    split_dir = out / split
    if split_dir.exists() or split_dir.is_symlink():
        raise ConfigError(f"{split_dir} exists: merge into a split that does not exist yet", field="out")
    for s in shards:
        if out.resolve() == s.folder.resolve():
            raise ConfigError(f"the output {out} is one of the shards", field="out")
    first = shards[0].folder
    is_test = split.startswith("test")
    targets: list[TestTarget] = []
    if is_test:
        for s in shards:
            path = s.folder / "test_targets_bop19.json"
            if not path.is_file():
                raise MissingPathError(f"{path} missing (a test split's shard writes it)", field="shards")
            targets += load_test_targets(path)
    if (out / "camera.json").is_file() and not filecmp.cmp(out / "camera.json", first / "camera.json", shallow=False):
        raise ConfigError(f"{out / 'camera.json'} exists with another camera: merge into another folder", field="out")
    for name in ("models", "models_eval"):
        if (out / name).is_dir() and not _same_tree(out / name, first / name):
            raise ConfigError(f"{out / name} exists with other models: merge into another folder", field="out")
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        mark_owned(out, MADE_BY, what="dataset")
    tmp = Path(tempfile.mkdtemp(dir=out, prefix=f".{split}.merge-"))
    try:
        images = 0
        for s in shards:
            for sid in range(*s.scenes):
                name = f"{sid:06d}"
                shutil.copytree(s.split_dir / name, tmp / name)
                with open(s.split_dir / name / "scene_camera.json", encoding="utf-8") as f:
                    images += len(json.load(f))
        complete = _completion_record(shards[0].split_dir)
        owner = _read_json(shards[0].split_dir / OWNED_MARKER) or {}
        scenes = sum(s.scenes[1] - s.scenes[0] for s in shards)
        marker = {k: v for k, v in owner.items() if k not in ("files", "created", "settings")}
        atomic_write_json(tmp / OWNED_MARKER, {**marker, "made_by": MADE_BY, "created": True,
                                               "files": [f"{s:06d}" for sh in shards for s in range(*sh.scenes)]})
        if complete is not None:
            name, record = complete
            atomic_write_json(tmp / name, {**record, "scenes": scenes, "images": images})
        for name in ("models", "models_eval"):
            if (first / name).is_dir() and not (out / name).is_dir():
                shutil.copytree(first / name, out / name)
        if not (out / "camera.json").is_file():
            shutil.copy2(first / "camera.json", out / "camera.json")
        os.replace(tmp, split_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if is_test:
        save_test_targets(out / "test_targets_bop19.json", sorted(targets, key=lambda t: (t.scene_id, t.im_id)))
    return MergeSummary(str(out), split, len(shards), scenes, images, missing)


def _read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _completion_record(split_dir: Path) -> tuple[str, dict] | None:
    """The completion record a shard's split folder carries (named in its marker), if any."""
    owner = _read_json(split_dir / OWNED_MARKER) or {}
    name = owner.get("complete_file")
    if not isinstance(name, str) or Path(name).name != name:
        return None
    record = _read_json(split_dir / name)
    return (name, record) if record is not None else None
