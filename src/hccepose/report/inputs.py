"""What the report reads: the prediction folder (run.json, timings.json, estimates.jsonl), the scores file
beside it (scores.json, scores_estimates.jsonl) and the dataset named in run.json; paths read from a file
never leave the folder that holds it (:func:`inside`)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from hccepose.core.io import check_complete
from hccepose.evaluate.api import estimates_path


def read_json(path: Path, what: str) -> dict:
    """A JSON object from ``path``; FileNotFoundError / ValueError naming the file and ``what`` it is."""
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise FileNotFoundError(f"{path}: cannot read the {what} ({exc})") from exc
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: the {what} is not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path}: the {what} must be a JSON object, got {type(data).__name__}")
    return data


def read_jsonl(path: Path) -> list[dict]:
    """One JSON object per non-blank line; ValueError naming the file and line of a bad one."""
    records = []
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: line {n} is not valid JSON ({exc})") from exc
        if not isinstance(record, dict):
            raise ValueError(f"{path}: line {n} must be a JSON object")
        records.append(record)
    return records


def inside(folder: Path, relative: object) -> Path | None:
    """``folder / relative`` when ``relative`` is a relative path that stays inside ``folder`` (no ``..``
    out of it, not absolute, no link leading out), else None: paths read from a file never escape it."""
    if not isinstance(relative, str) or not relative or "\0" in relative:
        return None
    rel = Path(relative)
    if rel.is_absolute() or ".." in rel.parts:
        return None
    path = folder / rel
    try:
        path.resolve().relative_to(folder.resolve())
    except (ValueError, OSError):
        return None
    return path


def resolve_scores_path(pred_dir: Path, scores_path: str | Path | None) -> Path:
    """The scores file: the one given, else PRED_DIR/scores.json, else PRED_DIR/../scores.json."""
    if scores_path is not None:
        path = Path(scores_path)
        if not path.is_file():
            raise FileNotFoundError(f"scores file not found: {path}")
        return path
    candidates = [pred_dir / "scores.json", pred_dir.parent / "scores.json"]
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(
        f"no scores file: looked for {candidates[0]} and {candidates[1]}; score the predictions with the eval "
        f"command first (writing its scores file), or name the scores file"
    )


def ids(record: dict) -> tuple[int, int, int] | None:
    """(scene_id, im_id, obj_id) of a record, or None when they are missing or not integers."""
    try:
        return int(record["scene_id"]), int(record["im_id"]), int(record["obj_id"])
    except (KeyError, TypeError, ValueError):
        return None


@dataclass
class ReportInputs:
    """Everything the page is made of; optional parts are None (or empty) when their file is missing."""

    pred_dir: Path
    scores_path: Path
    scores: dict
    errors: list[dict] = field(default_factory=list)  # scores_estimates.jsonl
    estimates: list[dict] | None = None  # estimates.jsonl
    run: dict | None = None
    timings: dict | None = None
    dataset: Path | None = None
    split: str | None = None
    notes: list[str] = field(default_factory=list)


def load_inputs(pred_dir: str | Path, scores_path: str | Path | None = None, dataset: str | Path | None = None,
                split: str | None = None) -> ReportInputs:
    """Read a complete prediction folder and its scores (FileNotFoundError / ValueError naming the file);
    missing optional files become notes."""
    pred_dir = Path(pred_dir)
    if not pred_dir.is_dir():
        raise FileNotFoundError(f"prediction folder not found: {pred_dir}")
    check_complete(pred_dir)
    path = resolve_scores_path(pred_dir, scores_path)
    inputs = ReportInputs(pred_dir, path, read_json(path, "scores file"))
    errors_path = estimates_path(path)
    if errors_path.is_file():
        records = read_jsonl(errors_path)
        inputs.errors = [r for r in records if ids(r) is not None]
        if len(inputs.errors) < len(records):
            inputs.notes.append(f"{errors_path.name}: {len(records) - len(inputs.errors)} line(s) without "
                                f"scene_id/im_id/obj_id ignored")
    else:
        inputs.notes.append(f"no per-estimate errors ({errors_path.name}): best/worst samples left out")
    if (pred_dir / "estimates.jsonl").is_file():
        inputs.estimates = read_jsonl(pred_dir / "estimates.jsonl")
    if (pred_dir / "run.json").is_file():
        inputs.run = read_json(pred_dir / "run.json", "run metadata")
    if (pred_dir / "timings.json").is_file():
        inputs.timings = read_json(pred_dir / "timings.json", "timings file")
    run = inputs.run or {}
    root = dataset if dataset is not None else run.get("dataset")
    inputs.split = split if split is not None else run.get("split")
    if root is not None:
        root = Path(root)
        if root.is_dir():
            inputs.dataset = root
        else:
            inputs.notes.append(f"dataset folder {root} not found: overlays left out")
    return inputs
