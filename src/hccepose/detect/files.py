"""Detection files beyond BOP's own: plain COCO results (image_id, category_id, bbox, score and no scene_id)
with a mapping from image_id to (scene_id, im_id), and the BOP19 protocol's per-target selection.

A mapping file is either a JSON object ``{"<image_id>": [scene_id, im_id], ...}`` or a COCO dataset JSON
(``{"images": [...]}``, as BOP's ``scene_gt_coco.json``) whose images carry ``scene_id`` and ``im_id`` (or
``image_id``) fields, or a ``file_name`` ending in ``<scene_id>/rgb/<im_id>.<ext>``.
"""

from __future__ import annotations

import json
import re
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hccepose.bop import BopFormatError, Detection, TestTarget, load_detections
from hccepose.bop.detections import _parse_detection
from hccepose.core.errors import ConfigError

_FILE_NAME = re.compile(r"(\d+)[/\\][a-z_]+[/\\](\d+)\.[A-Za-z]+$")


def _read(path: str | Path) -> Any:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"no such file: {path}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BopFormatError(f"{path}: not valid JSON ({e})") from e


def load_image_map(path: str | Path) -> dict[int, tuple[int, int]]:
    """image_id -> (scene_id, im_id) from a mapping file (see the module docstring)."""
    raw = _read(path)
    out: dict[int, tuple[int, int]] = {}
    if isinstance(raw, dict) and isinstance(raw.get("images"), list):
        for n, img in enumerate(raw["images"]):
            if not isinstance(img, dict) or "id" not in img:
                raise BopFormatError(f"{path}: images[{n}] has no 'id'")
            im_id = img.get("im_id", img.get("image_id"))
            if "scene_id" in img and im_id is not None:
                out[int(img["id"])] = (int(img["scene_id"]), int(im_id))
                continue
            m = _FILE_NAME.search(str(img.get("file_name", "")))
            if m is None:
                raise BopFormatError(f"{path}: images[{n}] has neither scene_id + im_id nor a file_name like "
                                     f"'000001/rgb/000005.png'")
            out[int(img["id"])] = (int(m.group(1)), int(m.group(2)))
        return out
    if isinstance(raw, dict):
        for key, value in raw.items():
            if not (isinstance(value, list) and len(value) == 2 and all(isinstance(v, int) for v in value)):
                raise BopFormatError(f"{path}: entry {key!r} must be [scene_id, im_id], got {value!r}")
            try:
                out[int(key)] = (value[0], value[1])
            except ValueError:
                raise BopFormatError(f"{path}: key {key!r} is not an integer image_id") from None
        return out
    raise BopFormatError(f"{path}: expected an image_id -> [scene_id, im_id] object or a COCO dataset with images")


def load_any_detections(path: str | Path, image_map: str | Path | None = None) -> list[Detection]:
    """BOP 2023 detections (with scene_id), or plain COCO results mapped through ``image_map``. A COCO file
    without a mapping, or an image_id the mapping lacks, is a ValueError naming the file."""
    raw = _read(path)
    if not isinstance(raw, list):
        raise BopFormatError(f"{path}: expected a JSON list of detections")
    if all(isinstance(e, dict) and "scene_id" in e for e in raw):
        return load_detections(path)
    if image_map is None:
        raise ConfigError(f"{path}: plain COCO results (no scene_id): give the image_id -> (scene_id, im_id) "
                          f"mapping: a scene_gt_coco.json-style COCO file or "
                          f'{{"image_id": [scene_id, im_id]}}', field="image_map")
    mapping = load_image_map(image_map)
    fixed = []
    for n, e in enumerate(raw):
        if not isinstance(e, dict) or "image_id" not in e:
            raise BopFormatError(f"{path}: item {n} has no 'image_id'")
        try:
            scene_id, im_id = mapping[int(e["image_id"])]
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{path}: item {n}: image_id {e.get('image_id')!r} is not in the mapping "
                             f"{image_map}") from None
        fixed.append({**e, "scene_id": scene_id, "image_id": im_id})
    return [_parse_detection(e, f"{path}: item {i}") for i, e in enumerate(fixed)]  # the BOP reader's checks


def select_for_targets(dets: Sequence[Detection], targets: Sequence[TestTarget]) -> list[Detection]:
    """The BOP19 protocol: per image and object, the ``inst_count`` best-scored detections of the targets
    (images and objects without a target are dropped)."""
    wanted = {(t.scene_id, t.im_id, t.obj_id): t.inst_count for t in targets}
    groups: dict[tuple[int, int, int], list[Detection]] = defaultdict(list)
    for d in dets:
        key = (d.scene_id, d.image_id, d.category_id)
        if key in wanted:
            groups[key].append(d)
    out = []
    for key, group in sorted(groups.items()):
        out.extend(sorted(group, key=lambda d: -d.score)[:wanted[key]])
    return out
