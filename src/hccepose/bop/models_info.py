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
from hccepose.core.model_info import ContinuousSymmetry, ModelInfo

_AXES = ("x", "y", "z")
#: tolerance on |R R^T - I|, |det R - 1| and the bottom row [0, 0, 0, 1] of a discrete symmetry (the BOP
#: files store 6-8 significant digits, so 1e-6 would reject real files; 1e-3 still rejects any scaling)
RIGID_TOL = 1e-3


def validate_model_info(info: ModelInfo, where: str) -> None:
    """Range checks of one models_info entry: diameter > 0, every size > 0, each discrete symmetry a rigid
    transform (R orthonormal with det +1, bottom row [0, 0, 0, 1], within RIGID_TOL). BopFormatError naming
    ``where`` and the field."""
    if not info.diameter > 0:
        raise BopFormatError(f"{where}: field 'diameter' must be > 0 (mm), got {info.diameter}")
    for a, size in zip(_AXES, info.size_xyz):
        if not size > 0:
            raise BopFormatError(f"{where}: field 'size_{a}' must be > 0 (mm), got {size} (a flat or empty "
                                 f"bounding box cannot normalise object coordinates)")
    for i, S in enumerate(info.symmetries_discrete):
        name = f"symmetries_discrete[{i}]"
        R = S[:3, :3]
        ortho = float(np.abs(R @ R.T - np.eye(3)).max())
        det = float(np.linalg.det(R))
        bottom = float(np.abs(S[3] - np.array([0.0, 0.0, 0.0, 1.0])).max())
        if ortho > RIGID_TOL or abs(det - 1.0) > RIGID_TOL or bottom > RIGID_TOL:
            raise BopFormatError(f"{where}: field '{name}' is not a rigid transform (max |R R^T - I| = "
                                 f"{ortho:.3g}, det R = {det:.6g}, bottom row {S[3].tolist()}; tolerance "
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
