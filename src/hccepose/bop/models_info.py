"""models_info.json records: per object diameter, bounding box and symmetries (mm)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hccepose.bop._util import (
    as_float,
    as_floats,
    check_finite,
    floats_list,
    get_field,
    int_key,
    read_json,
    require_dict,
    require_list,
    write_json,
)
from hccepose.bop.errors import BopFormatError
from hccepose.core.model_info import ContinuousSymmetry, ModelInfo

_AXES = ("x", "y", "z")


def _parse_model_info(entry: object, where: str) -> ModelInfo:
    entry = require_dict(entry, where)
    diameter = as_float(get_field(entry, "diameter", where), "diameter", where)
    mins = np.array([as_float(get_field(entry, f"min_{a}", where), f"min_{a}", where) for a in _AXES])
    sizes = np.array([as_float(get_field(entry, f"size_{a}", where), f"size_{a}", where) for a in _AXES])
    disc = [
        as_floats(s, 16, f"symmetries_discrete[{i}]", where).reshape(4, 4)
        for i, s in enumerate(require_list(entry.get("symmetries_discrete", []), f"{where} 'symmetries_discrete'"))
    ]
    cont = []
    for i, s in enumerate(require_list(entry.get("symmetries_continuous", []), f"{where} 'symmetries_continuous'")):
        w = f"{where} symmetries_continuous[{i}]"
        axis = as_floats(get_field(s, "axis", w), 3, "axis", w)
        if not np.linalg.norm(axis) > 0:
            raise BopFormatError(f"{w}: field 'axis' is the zero vector")
        offset = as_floats(get_field(s, "offset", w), 3, "offset", w)
        cont.append(ContinuousSymmetry(axis=axis, offset=offset))
    return ModelInfo(diameter=diameter, min_xyz=mins, size_xyz=sizes, symmetries_discrete=disc,
                     symmetries_continuous=cont)


def load_models_info(path: str | Path) -> dict[int, ModelInfo]:
    """Read models_info.json -> {obj_id: ModelInfo} (sorted by obj id)."""
    data = require_dict(read_json(path), str(path))
    infos = {int_key(k, str(path)): _parse_model_info(v, f"{path}: object {k}") for k, v in data.items()}
    return dict(sorted(infos.items()))


def save_models_info(path: str | Path, infos: dict[int, ModelInfo]) -> None:
    """Write {obj_id: ModelInfo} as models_info.json (symmetry keys only where there are symmetries)."""
    out: dict[str, dict] = {}
    for obj_id, info in sorted(infos.items()):
        where = f"{path}: object {obj_id}"
        entry: dict = {"diameter": float(info.diameter)}
        check_finite(np.array([info.diameter]), "diameter", where)
        check_finite(info.min_xyz, "min_xyz", where)
        check_finite(info.size_xyz, "size_xyz", where)
        for a, lo, size in zip(_AXES, info.min_xyz, info.size_xyz):
            entry[f"min_{a}"] = float(lo)
            entry[f"size_{a}"] = float(size)
        if info.symmetries_discrete:
            entry["symmetries_discrete"] = [floats_list(s) for s in info.symmetries_discrete]
        if info.symmetries_continuous:
            entry["symmetries_continuous"] = [
                {"axis": floats_list(s.axis), "offset": floats_list(s.offset)} for s in info.symmetries_continuous
            ]
        out[str(int(obj_id))] = entry
    write_json(path, out)
