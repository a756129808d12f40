"""models_info.json records: per object diameter, bounding box and symmetries (mm)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hccepose.bop._util import (
    as_float,
    as_floats,
    check_finite,
    get_field,
    int_key,
    read_json,
    require_dict,
    require_list,
    write_json,
)
from hccepose.bop.errors import BopFormatError
from hccepose.core.geometry import ROTATION_TOL, rotation_problem
from hccepose.core.model_info import ContinuousSymmetry, ModelInfo

_AXES = ("x", "y", "z")
#: tolerance on the bottom row [0, 0, 0, 1] of a discrete symmetry; its R is checked by
#: :func:`hccepose.core.geometry.rotation_problem` (within ``ROTATION_TOL``, the same 1e-3: the BOP files store
#: 6-8 significant digits, so 1e-6 would reject real files; 1e-3 still rejects any scaling)
RIGID_TOL = ROTATION_TOL


def validate_model_info(info: ModelInfo, where: str) -> None:
    """Range checks of one models_info entry: diameter > 0, every size > 0, each discrete symmetry a rigid
    transform (R a rotation, bottom row [0, 0, 0, 1] within RIGID_TOL). BopFormatError naming ``where`` and the
    field."""
    if not info.diameter > 0:
        raise BopFormatError(f"{where}: field 'diameter' must be > 0 (mm), got {info.diameter}")
    for a, size in zip(_AXES, info.size_xyz):
        if not size > 0:
            raise BopFormatError(f"{where}: field 'size_{a}' must be > 0 (mm), got {size} (a flat or empty "
                                 f"bounding box cannot normalise object coordinates)")
    for i, S in enumerate(info.symmetries_discrete):
        name = f"symmetries_discrete[{i}]"
        problem = rotation_problem(S[:3, :3])
        bottom = float(np.abs(S[3] - np.array([0.0, 0.0, 0.0, 1.0])).max())
        if problem or bottom > RIGID_TOL:
            what = f"its R is {problem}" if problem else f"its bottom row is {S[3].tolist()}, not [0, 0, 0, 1]"
            raise BopFormatError(f"{where}: field '{name}' is not a rigid transform ({what}; tolerance "
                                 f"{RIGID_TOL})")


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
    info = ModelInfo(diameter=diameter, min_xyz=mins, size_xyz=sizes, symmetries_discrete=disc,
                     symmetries_continuous=cont)
    validate_model_info(info, where)
    return info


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
        check_finite(np.array([info.diameter]), "diameter", where)
        check_finite(info.min_xyz, "min_xyz", where)
        check_finite(info.size_xyz, "size_xyz", where)
        for S in info.symmetries_discrete:
            check_finite(S, "symmetries_discrete", where)
        validate_model_info(info, where)
        out[str(int(obj_id))] = info.to_dict()  # the one serialiser of a ModelInfo (checkpoints store the same)
    write_json(path, out)
