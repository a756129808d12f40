"""``hccepose models``: write a BOP ``models/`` folder (obj_XXXXXX.ply + models_info.json) from mesh files or
built-in objects, or list the built-in objects; ``--detect-symmetries`` finds the symmetries from the meshes
(:mod:`hccepose.symmetry`)."""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

from hccepose.bop import ModelInfo, load_models_info
from hccepose.bop.models_dir import MODEL_FILE_RE, save_models_dir
from hccepose.core.geometry import full_rotation
from hccepose.core.io import atomic_write_text
from hccepose.mesh import (
    MESH_EXTENSIONS,
    Mesh,
    MeshError,
    centred,
    compute_model_info,
    load_mesh,
    mesh_problems,
    shift_symmetries,
)
from hccepose.symmetry import Symmetries, detect_symmetries, symmetries_dict

log = logging.getLogger(__name__)

DEFAULT_SYMMETRY_TOLERANCE = 0.01


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--meshes", nargs="+", metavar="FILE_OR_DIR", default=[],
                        help="mesh files (PLY/OBJ/STL) or folders of them; each is centred at its bounding-box "
                             "centre; symmetries come from a models_info.json beside obj_XXXXXX files, else none "
                             "(--detect-symmetries finds them from the meshes)")
    parser.add_argument("--builtin", nargs="+", metavar="NAME", default=[],
                        help="built-in objects to write (with their symmetries); see --list-builtin")
    parser.add_argument("--out", type=Path, help="the models/ folder to write (files there are overwritten)")
    parser.add_argument("--scale", type=float, default=1.0,
                        help="multiply mesh vertices by this (1000 for meshes in metres); default 1")
    parser.add_argument("--ids", nargs="+", type=int, metavar="ID",
                        help="object ids, one per mesh in order (--meshes first, then --builtin); default: the "
                             "number in obj_XXXXXX file names if all have one, else 1, 2, ...")
    parser.add_argument("--ascii", action="store_true", help="write ascii PLY (default binary)")
    parser.add_argument("--strict", action="store_true",
                        help="refuse (write nothing) when a mesh looks wrong: metre-scale (diameter < 5 mm), "
                             "flat, degenerate faces or not watertight; without it these are warnings")
    parser.add_argument("--list-builtin", action="store_true", help="list the built-in objects and exit")
    parser.add_argument("--detect-symmetries", action="store_true",
                        help="find each mesh's rotation symmetries (discrete and continuous, colours included where "
                             "the mesh has them) and write them, with the measured residuals (mm), into "
                             "models_info.json in place of any given ones")
    parser.add_argument("--ignore-colours", action="store_true",
                        help="with --detect-symmetries: the shape alone decides (a coloured or textured mesh's "
                             "colours do not rule a symmetry out)")
    parser.add_argument("--symmetry-tolerance", type=float, metavar="FRACTION",
                        help=f"with --detect-symmetries: the largest surface distance a symmetry may leave, as a "
                             f"fraction of the diameter (default {DEFAULT_SYMMETRY_TOLERANCE})")


def _mesh_files(items: list[str]) -> list[Path]:
    files: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in MESH_EXTENSIONS)
            if not found:
                raise MeshError(f"--meshes: folder {p} holds no {'/'.join(MESH_EXTENSIONS)} files")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise FileNotFoundError(f"--meshes: no such file or folder: {p}")
    return files


def _default_ids(files: list[Path], n_builtin: int) -> list[int]:
    numbers = [MODEL_FILE_RE.match(f.name) for f in files]
    if files and all(numbers) and len({int(m.group(1)) for m in numbers}) == len(files):
        ids = [int(m.group(1)) for m in numbers]
        return ids + [max(ids) + 1 + k for k in range(n_builtin)]
    return list(range(1, len(files) + n_builtin + 1))


def _source_info(f: Path, cache: dict[Path, dict[int, ModelInfo]]) -> ModelInfo | None:
    """The models_info entry of a BOP model file ``obj_XXXXXX.*`` from a models_info.json beside it, if any
    (its symmetries are carried over, moved with the centring)."""
    match = MODEL_FILE_RE.match(f.name)
    info_path = f.parent / "models_info.json"
    if match is None or not info_path.is_file():
        return None
    if f.parent not in cache:
        cache[f.parent] = load_models_info(info_path)
    return cache[f.parent].get(int(match.group(1)))


def list_builtin() -> str:
    from hccepose.synth.objects import BUILTIN_OBJECTS, DEFAULT_OBJECT, builtin_object, describe

    lines = [f"{len(BUILTIN_OBJECTS)} built-in objects (default: {DEFAULT_OBJECT}):"]
    for name in BUILTIN_OBJECTS:
        mesh, info = builtin_object(name)
        kind = ("continuous" if info.symmetries_continuous else "discrete" if info.symmetries_discrete
                else "asymmetric")
        lines.append(f"  {name:8s} {kind:10s} diameter {info.diameter:6.1f} mm, {len(mesh.faces)} faces: "
                     f"{describe(name)}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.list_builtin:
        print(list_builtin())
        return 0
    if args.out is None or not (args.meshes or args.builtin):
        raise ValueError("give --out and --meshes and/or --builtin (or --list-builtin)")
    tolerance = getattr(args, "symmetry_tolerance", None)
    detect = getattr(args, "detect_symmetries", False)
    if tolerance is not None and not detect:
        raise ValueError("--symmetry-tolerance needs --detect-symmetries")
    tolerance = DEFAULT_SYMMETRY_TOLERANCE if tolerance is None else tolerance
    if detect and not (0 < tolerance < 1):
        raise ValueError(f"--symmetry-tolerance: a fraction of the diameter in (0, 1), got {tolerance}")
    meshes, infos = build_models(args.meshes, args.builtin, args.scale, args.ids)
    ignore_colours = bool(getattr(args, "ignore_colours", False))
    if ignore_colours and not detect:
        raise ValueError("--ignore-colours needs --detect-symmetries")
    detected = detect_all(meshes, infos, tolerance, colour=not ignore_colours) if detect else {}
    problems = {obj_id: mesh_problems(m) for obj_id, m in meshes.items()}
    for obj_id, found in problems.items():
        for problem in found:
            log.warning("object %d (%s): %s", obj_id, meshes[obj_id].name, problem)
    bad = {obj_id: found for obj_id, found in problems.items() if found}
    if bad and args.strict:
        first = next(iter(bad))
        raise ValueError(f"--strict: {len(bad)} mesh(es) failed the sanity checks, e.g. object {first} "
                         f"({meshes[first].name}): {'; '.join(bad[first])}; nothing written")
    info_path = save_models_dir(args.out, meshes, infos, binary=not args.ascii)
    if detected:
        add_residuals(info_path, detected)
    for obj_id, info in infos.items():
        sym = ("every rotation (SO(3))" if full_rotation(info) is not None else "continuous"
               if info.symmetries_continuous else "discrete" if info.symmetries_discrete else "none")
        print(f"obj {obj_id:6d}  {meshes[obj_id].name:20s} diameter {info.diameter:8.2f} mm  "
              f"size {' x '.join(f'{s:.1f}' for s in info.size_xyz)} mm  faces {len(meshes[obj_id].faces)}  "
              f"symmetries {sym}" + (f"  WARNING {len(problems[obj_id])} problem(s)" if problems[obj_id] else ""))
    for obj_id, found in detected.items():
        text = found.describe()
        if found.colour_ruled_out and not found.discrete and not found.continuous:
            text = text.replace("ignore the colours", "--ignore-colours")
        print(f"obj {obj_id:6d}  detected symmetries: {text}")
    print("object ids: " + ", ".join(f"{meshes[i].name} -> {i}" for i in infos))
    print(f"wrote {len(meshes)} models and {info_path}")
    return 0


def detect_all(meshes: dict[int, Mesh], infos: dict[int, ModelInfo], tolerance: float,
               colour: bool = True) -> dict[int, Symmetries]:
    """Detect each mesh's symmetries (``colour``: the colours must match too) and put them into its ModelInfo (in
    place, replacing given ones); one progress line per mesh before its search."""
    found: dict[int, Symmetries] = {}
    for k, (obj_id, mesh) in enumerate(meshes.items()):
        print(f"[{k + 1}/{len(meshes)}] detecting the symmetries of object {obj_id} ({mesh.name}, "
              f"{len(mesh.faces)} faces{', colours ignored' if not colour else ''}) ...", flush=True)
        t0 = time.perf_counter()
        found[obj_id] = detect_symmetries(mesh, tolerance, colour=colour,
                                          on_progress=lambda text, n=k: print(f"[{n + 1}/{len(meshes)}] {text}",
                                                                              flush=True))
        print(f"[{k + 1}/{len(meshes)}] object {obj_id}: {time.perf_counter() - t0:.1f} s", flush=True)
        old = infos[obj_id]
        if old.is_symmetric:
            log.info("object %d (%s): the given symmetries (%d discrete, %d continuous) are replaced by the "
                     "detected ones", obj_id, mesh.name, len(old.symmetries_discrete), len(old.symmetries_continuous))
        infos[obj_id] = ModelInfo(diameter=old.diameter, min_xyz=old.min_xyz, size_xyz=old.size_xyz,
                                  symmetries_discrete=found[obj_id].discrete,
                                  symmetries_continuous=found[obj_id].continuous)
    return found


def add_residuals(info_path: Path, detected: dict[int, Symmetries]) -> None:
    """Add the measured residuals (mm) and the tolerance beside each object's symmetries in models_info.json
    (readers of models_info ignore keys they do not know)."""
    data = json.loads(Path(info_path).read_text())
    for obj_id, found in detected.items():
        entry = symmetries_dict(found)
        data[str(obj_id)].update({k: v for k, v in entry.items() if not k.startswith("symmetries_") or
                                  k.endswith("_residuals")})
    lines = [f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in data.items()]  # BOP's layout: one object a line
    atomic_write_text(info_path, "{\n" + ",\n".join(lines) + "\n}\n")


def build_models(mesh_items: list[str], builtin: list[str], scale: float = 1.0,
                 ids: list[int] | None = None) -> tuple[dict[int, Mesh], dict[int, ModelInfo]]:
    """Meshes (centred at their bounding-box centres) and models_info by object id, from mesh files/folders
    and built-in object names."""
    from hccepose.synth.objects import BUILTIN_OBJECTS, builtin_object

    unknown = [n for n in builtin if n not in BUILTIN_OBJECTS]
    if unknown:
        raise ValueError(f"--builtin: unknown object(s) {unknown}; choose from {', '.join(BUILTIN_OBJECTS)}")
    files = _mesh_files(mesh_items)
    n = len(files) + len(builtin)
    if ids is None:
        ids = _default_ids(files, len(builtin))
    if len(ids) != n:
        raise ValueError(f"--ids: got {len(ids)} ids for {n} meshes")
    if len(set(ids)) != n or min(ids) < 1:
        raise ValueError(f"--ids: ids must be distinct positive integers, got {ids}")
    meshes: dict[int, Mesh] = {}
    infos: dict[int, ModelInfo] = {}
    source_infos: dict[Path, dict[int, ModelInfo]] = {}
    for obj_id, f in zip(ids, files):
        mesh, offset = centred(load_mesh(f, scale=scale))
        if abs(offset).max() > 1e-6 * max(1.0, abs(mesh.vertices).max()):
            log.info("%s: moved by %s mm to centre its bounding box", f, -offset)
        source = _source_info(f, source_infos)
        disc, cont = (shift_symmetries(source.symmetries_discrete, source.symmetries_continuous, offset, scale)
                      if source is not None else ([], []))
        meshes[obj_id], infos[obj_id] = mesh, compute_model_info(mesh, disc, cont)
    for obj_id, name in zip(ids[len(files):], builtin):
        meshes[obj_id], infos[obj_id] = builtin_object(name)
    return meshes, infos
