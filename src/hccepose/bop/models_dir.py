"""BOP ``models/`` folders: ``obj_XXXXXX.ply`` meshes beside models_info.json, read and written together."""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from pathlib import Path

from hccepose.bop.models_info import load_models_info, save_models_info
from hccepose.core.deprecation import deprecated_alias
from hccepose.core.io import prepare_output_folder
from hccepose.core.model_info import ModelInfo
from hccepose.mesh import Mesh, MeshError, compute_model_info, load_mesh, save_mesh

log = logging.getLogger(__name__)

#: the command name in the marker of a models folder (core.io.OWNED_MARKER)
MADE_BY = "hccepose models"
MODEL_FILE_RE = re.compile(r"^obj_(\d+)\.(ply|obj|stl)$", re.IGNORECASE)


def model_filename(obj_id: int) -> str:
    """BOP model file name of an object id: ``obj_000001.ply``."""
    return f"obj_{int(obj_id):06d}.ply"


def save_models_dir(out_dir: str | Path, meshes: Mapping[int, Mesh], infos: Mapping[int, ModelInfo] | None = None,
                     binary: bool = True) -> Path:
    """Write a BOP ``models/`` folder: ``obj_{id:06d}.ply`` per mesh and ``models_info.json`` (computed from
    the meshes, without symmetries, when ``infos`` is None). The folder is marked as made by hccepose; the
    files of an earlier write there are replaced, while a folder hccepose did not make is refused when it
    already holds one of the files (core.io.prepare_output_folder). Returns the path of models_info.json."""
    out_dir = Path(out_dir)
    if not meshes:
        raise ValueError(f"save_models_dir({out_dir}): no meshes given")
    if infos is None:
        infos = {obj_id: compute_model_info(m) for obj_id, m in meshes.items()}
    missing = sorted(set(meshes) - set(infos))
    if missing:
        raise ValueError(f"save_models_dir({out_dir}): infos has no entry for object ids {missing}")
    names = [model_filename(i) for i in sorted(meshes)]
    names += [Path(n).with_suffix(".png").name for n, m in zip(names, (meshes[i] for i in sorted(meshes)))
              if m.texture is not None]
    prepare_output_folder(out_dir, MADE_BY, names + ["models_info.json"], None, f"models folder {out_dir}")
    for obj_id, m in sorted(meshes.items()):
        save_mesh(m, out_dir / model_filename(obj_id), binary=binary)
    info_path = out_dir / "models_info.json"
    save_models_info(info_path, {int(i): infos[i] for i in sorted(meshes)})
    return info_path


def find_model_files(models_dir: str | Path) -> dict[int, Path]:
    """``obj_XXXXXX.{ply,obj,stl}`` files of a folder by object id (PLY preferred when several exist)."""
    found: dict[int, Path] = {}
    for f in sorted(Path(models_dir).iterdir()):
        match = MODEL_FILE_RE.match(f.name)
        if match and f.is_file():
            obj_id = int(match.group(1))
            if obj_id not in found or f.suffix.lower() == ".ply":
                found[obj_id] = f
    return found


def load_models_dir(models_dir: str | Path) -> tuple[dict[int, Mesh], dict[int, ModelInfo]]:
    """Read a BOP ``models/`` folder: meshes and models_info by object id. Without models_info.json the
    infos are computed from the meshes (no symmetries; a warning is logged); an object listed in
    models_info.json without a model file is an error naming the id."""
    models_dir = Path(models_dir)
    if not models_dir.is_dir():
        raise FileNotFoundError(f"models folder not found: {models_dir}")
    files = find_model_files(models_dir)
    info_path = models_dir / "models_info.json"
    if info_path.is_file():
        infos = dict(load_models_info(info_path))
        missing = sorted(set(infos) - set(files))
        if missing:
            raise MeshError(f"{info_path}: object id(s) {missing} have no model file in {models_dir} "
                            f"(expected e.g. {model_filename(missing[0])})")
    else:
        if not files:
            raise MeshError(f"{models_dir}: no models_info.json and no obj_XXXXXX.ply model files")
        log.warning("%s: no models_info.json; computing diameters and boxes from the meshes (no symmetries)",
                    models_dir)
        infos = {}
    meshes = {obj_id: load_mesh(f) for obj_id, f in sorted(files.items())}
    extra = sorted(set(meshes) - set(infos))
    if extra and infos:
        log.warning("%s: objects %s are not in models_info.json; computing their info (no symmetries)",
                    models_dir, extra)
    for obj_id in extra:
        infos[obj_id] = compute_model_info(meshes[obj_id])
    return meshes, {i: infos[i] for i in sorted(infos)}


# the names before load_* / save_*, kept one release
write_models_dir = deprecated_alias(save_models_dir, "write_models_dir")
