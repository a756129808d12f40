"""Test targets: test_targets_bop19.json (6D localization: which (image, object) pairs are evaluated, and how
many instances each) and test_targets_bop24.json (6D detection, BOP 2024: only which images; the objects in
them are not given)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hccepose.bop._util import as_int, get_field, read_json, require_list, write_json
from hccepose.bop.errors import BopFormatError


@dataclass(frozen=True)
class TestTarget:
    """``inst_count`` instances of ``obj_id`` to be found in image ``im_id`` of scene ``scene_id``."""

    __test__ = False  # not a pytest test class

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


_FIELDS = ("scene_id", "im_id", "obj_id", "inst_count")
_IMAGE_FIELDS = ("scene_id", "im_id")
#: the smallest value of each target field (ids are non-negative, objects start at 1, a target has an instance)
_LOWEST = {"scene_id": 0, "im_id": 0, "obj_id": 1, "inst_count": 1}


@dataclass(frozen=True)
class ImageTarget:
    """Image ``im_id`` of scene ``scene_id`` is a test image of the 6D detection task (test_targets_bop24.json).

    Its evaluation (BOP 2024): every GT instance of the image counts, those under 10 % visible are ignored
    (neither true nor false positives); at most 100 estimates per image.
    """

    scene_id: int
    im_id: int


def load_test_targets(path: str | Path) -> list[TestTarget]:
    """Read test_targets_bop19.json (a JSON list of {scene_id, im_id, obj_id, inst_count})."""
    items = require_list(read_json(path), str(path))
    out = []
    for i, e in enumerate(items):
        where = f"{path}: item {i}"
        target = TestTarget(*(as_int(get_field(e, f, where), f, where) for f in _FIELDS))
        for name, low in _LOWEST.items():
            if getattr(target, name) < low:
                raise BopFormatError(f"{where}: field '{name}' must be >= {low}, got {getattr(target, name)}")
        out.append(target)
    return out


def check_targets_exist(targets: list[TestTarget], split: Any, obj_ids: set[int], where: str) -> list[TestTarget]:
    """``targets``, checked: BopFormatError naming ``where`` (the targets file) for a target whose scene or image
    is not in the ``split`` (a :class:`hccepose.bop.BopSplit`) or whose object is not among ``obj_ids``."""
    scenes = set(split.scene_ids)
    images: dict[int, set[int]] = {}
    for k, t in enumerate(targets):
        w = f"{where}: item {k}"
        if t.obj_id not in obj_ids:
            raise BopFormatError(f"{w}: field 'obj_id' {t.obj_id} is not a model of the dataset ({sorted(obj_ids)})")
        if t.scene_id not in scenes:
            raise BopFormatError(f"{w}: field 'scene_id' {t.scene_id} is not a scene of {split.path}")
        if t.scene_id not in images:
            images[t.scene_id] = set(split.scene(t.scene_id).image_ids)
        if t.im_id not in images[t.scene_id]:
            raise BopFormatError(f"{w}: field 'im_id' {t.im_id} is not an image of scene {t.scene_id} in "
                                 f"{split.path}")
    return targets


def save_test_targets(path: str | Path, targets: list[TestTarget]) -> None:
    """Write test_targets_bop19.json."""
    write_json(path, [{f: int(getattr(t, f)) for f in _FIELDS} for t in targets])


def load_image_targets(path: str | Path) -> list[ImageTarget]:
    """Read test_targets_bop24.json (a JSON list of {scene_id, im_id}); a BOP19 file gives its distinct images."""
    items = require_list(read_json(path), str(path))
    out: dict[tuple[int, int], ImageTarget] = {}
    for i, e in enumerate(items):
        where = f"{path}: item {i}"
        t = ImageTarget(*(as_int(get_field(e, f, where), f, where) for f in _IMAGE_FIELDS))
        out.setdefault((t.scene_id, t.im_id), t)
    return list(out.values())


def save_image_targets(path: str | Path, targets: list[ImageTarget]) -> None:
    """Write test_targets_bop24.json."""
    write_json(path, [{f: int(getattr(t, f)) for f in _IMAGE_FIELDS} for t in targets])


def is_image_targets_file(path: str | Path) -> bool:
    """Whether a targets file lists images only (test_targets_bop24.json) rather than (image, object,
    inst_count) entries (test_targets_bop19.json): its first entry has no ``obj_id``."""
    items = require_list(read_json(path), str(path))
    return bool(items) and isinstance(items[0], dict) and "obj_id" not in items[0]
