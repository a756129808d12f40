"""The BOP pose results CSV (``scene_id,im_id,obj_id,score,R,t,time``) and its file-name rule."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hccepose.bop.errors import BopFormatError
from hccepose.core.deprecation import deprecated_alias
from hccepose.core.geometry import rotation_problem, translation_problem
from hccepose.core.io import atomic_write_text
from hccepose.core.records import ArrayRecord, array_field

HEADER = "scene_id,im_id,obj_id,score,R,t,time"
_COLUMNS = HEADER.split(",")


@dataclass(eq=False)
class PoseResult(ArrayRecord):
    """One pose estimate: x_cam = R @ x_model + t (mm); ``time`` in seconds (-1 unknown), one per image."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0

    def __post_init__(self) -> None:
        self.scene_id, self.im_id, self.obj_id = int(self.scene_id), int(self.im_id), int(self.obj_id)
        self.score, self.time = float(self.score), float(self.time)
        self.R = array_field(self.R, (3, 3), "PoseResult.R")
        self.t = array_field(self.t, (3,), "PoseResult.t")


def results_filename(method: str, dataset: str, split: str, split_type: str | None = None) -> str:
    """BOP file name ``METHOD_DATASET-SPLIT[-SPLITTYPE].csv``; METHOD may not contain ``_`` (use ``-``)."""
    if not method or "_" in method:
        raise ValueError(f"results_filename: method {method!r} must be non-empty and contain no '_' "
                         f"(BOP splits the file name at '_'; use '-' instead)")
    for name, value in (("dataset", dataset), ("split", split), ("split_type", split_type)):
        if value is None and name == "split_type":
            continue
        if not value or "_" in value or "-" in value:
            raise ValueError(f"results_filename: {name} {value!r} must be non-empty and contain no '_' or '-'")
    tail = f"{dataset}-{split}" + (f"-{split_type}" if split_type else "")
    return f"{method}_{tail}.csv"


def parse_results_filename(name: str | Path) -> tuple[str, str, str, str | None]:
    """Inverse of results_filename: ``(method, dataset, split, split_type)``."""
    stem = Path(name).name
    if not stem.endswith(".csv"):
        raise ValueError(f"{name}: a BOP results file name ends with .csv")
    parts = stem[: -len(".csv")].split("_")
    info = parts[1].split("-") if len(parts) == 2 else []
    if len(parts) != 2 or len(info) not in (2, 3) or not all(parts + info):
        raise ValueError(f"{name}: not of the form METHOD_DATASET-SPLIT[-SPLITTYPE].csv")
    return parts[0], info[0], info[1], info[2] if len(info) == 3 else None


def _validate(results: list[PoseResult], where: list[str]) -> None:
    """Each pose finite and a rotation; one time per image. ``where[i]`` locates row i in messages."""
    times: dict[tuple[int, int], tuple[float, str]] = {}
    for r, w in zip(results, where):
        for name, value in (("score", np.array([r.score])), ("R", r.R), ("t", r.t), ("time", np.array([r.time]))):
            if not np.isfinite(value).all():
                raise BopFormatError(f"{w}: field '{name}' contains NaN/inf")
        problem = rotation_problem(r.R)
        if problem:
            raise BopFormatError(f"{w}: field 'R' is {problem}")
        key = (r.scene_id, r.im_id)
        if key in times and times[key][0] != r.time:
            raise BopFormatError(
                f"{w}: field 'time' is {r.time} but {times[key][1]} gives {times[key][0]} for the same image "
                f"(scene {key[0]}, image {key[1]}); BOP needs one time per image"
            )
        times.setdefault(key, (r.time, w))


def _fmt(x: float) -> str:
    return repr(float(x))


def save_results_csv(path: str | Path, results: list[PoseResult]) -> None:
    """Write a BOP results CSV; rejects NaN poses, non-rotations and two times for one image."""
    results = list(results)
    _validate(results, [f"{path}: result {i} (scene {r.scene_id}, image {r.im_id})" for i, r in enumerate(results)])
    lines = [HEADER]
    for r in results:
        R = " ".join(_fmt(v) for v in r.R.ravel())
        t = " ".join(_fmt(v) for v in r.t)
        lines.append(f"{r.scene_id},{r.im_id},{r.obj_id},{_fmt(r.score)},{R},{t},{_fmt(r.time)}")
    atomic_write_text(path, "\n".join(lines) + "\n")


def _numbers(text: str, n: int | None, name: str, where: str) -> list[float]:
    parts = text.split()
    if n is not None and len(parts) != n:
        raise BopFormatError(f"{where}: field '{name}' must hold {n} space-separated numbers, got {len(parts)}")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise BopFormatError(f"{where}: field '{name}' is not numeric: {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise BopFormatError(f"{where}: field '{name}' contains NaN/inf: {text!r}")
    return vals


def _int(text: str, name: str, where: str) -> int:
    try:
        return int(text.strip())
    except ValueError:
        raise BopFormatError(f"{where}: field '{name}' must be an integer, got {text!r}") from None


def load_results_csv(path: str | Path) -> list[PoseResult]:
    """Read and validate a BOP results CSV (7 fields per row, finite values, R a rotation, one time per image)."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except FileNotFoundError:
        raise BopFormatError(f"{path}: file not found") from None
    if not lines or [c.strip() for c in lines[0].split(",")] != _COLUMNS:
        got = lines[0] if lines else "(empty file)"
        raise BopFormatError(f"{path}: line 1: header must be '{HEADER}', got {got!r}")
    results, where = [], []
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        w = f"{path}: line {lineno}"
        fields = line.split(",")
        if len(fields) != len(_COLUMNS):
            raise BopFormatError(f"{w}: expected {len(_COLUMNS)} fields ({HEADER}), got {len(fields)}")
        scene_id, im_id, obj_id = (_int(fields[i], _COLUMNS[i], w) for i in range(3))
        score = _numbers(fields[3], 1, "score", w)[0]
        R = np.array(_numbers(fields[4], 9, "R", w)).reshape(3, 3)
        t = np.array(_numbers(fields[5], 3, "t", w))
        problem = translation_problem(t)
        if problem is not None:
            raise BopFormatError(f"{w}: field 't' {problem}")
        time = _numbers(fields[6], 1, "time", w)[0]
        results.append(PoseResult(scene_id, im_id, obj_id, score, R, t, time))
        where.append(w)
    _validate(results, where)
    return results


# the names before load_* / save_*, kept one release
write_results_csv = deprecated_alias(save_results_csv, "write_results_csv")
read_results_csv = deprecated_alias(load_results_csv, "read_results_csv")
