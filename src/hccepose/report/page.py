"""``hccepose report``: one self-contained HTML page (index.html, PNGs beside it, no scripts or external assets)
for a prediction folder and its scores.

It reads exactly what ``hccepose predict`` and ``hccepose eval`` write (docs/INTERFACES.md): ``scores.json``
and ``scores_estimates.jsonl`` (required: the scores), and, each optional, ``run.json``, ``timings.json``,
``estimates.jsonl``, ``coords/*.npz``, the BOP dataset (images, models, GT) and the ``metrics.jsonl`` of the
training runs in run.json's checkpoints. Sections, each in its module: run metadata with a warning when the
boxes are the GT oracle (:mod:`.run_info`), training (:mod:`.training`), scores overall, per object and by
visibility, recall-vs-threshold curves (:mod:`.scores`), the best and worst estimates by MSSD / diameter with
overlays and predicted-beside-GT code maps (:mod:`.samples`, :mod:`.codemaps`), and the timings per stage.
A missing optional input leaves its section out with a note.
"""

from __future__ import annotations

import datetime
from pathlib import Path

from hccepose.core.io import atomic_write_text, claim_output_folder
from hccepose.report.html import CSS, esc, note
from hccepose.report.inputs import ReportInputs, inside, load_inputs, resolve_scores_path
from hccepose.report.run_info import ORACLE_SOURCE, is_oracle, section_run, section_timings
from hccepose.report.samples import (
    EST_COLOUR,
    GT_COLOUR,
    group_estimates,
    join_estimate,
    relative_error,
    section_samples,
    select_samples,
)
from hccepose.report.scores import plot_curves, section_curves, section_scores, section_visibility
from hccepose.report.training import load_training_runs, section_training, undertrained_warning

__all__ = [
    "EST_COLOUR", "GT_COLOUR", "MADE_BY", "ORACLE_SOURCE", "ReportInputs", "group_estimates", "inside", "is_oracle",
    "join_estimate", "load_inputs", "plot_curves", "relative_error", "resolve_scores_path", "select_samples",
    "write_report",
]

#: the command name in the marker of a report folder (core.io.OWNED_MARKER)
MADE_BY = "hccepose report"


def _prepare_out(inputs: ReportInputs, out_dir: str | Path | None) -> Path:
    out = Path(out_dir) if out_dir is not None else inputs.pred_dir / "report"
    return claim_output_folder(out, MADE_BY, "report output folder", apart={"dataset": inputs.dataset})


def write_report(pred_dir: str | Path, scores_path: str | Path | None = None, dataset: str | Path | None = None,
                 split: str | None = None, out_dir: str | Path | None = None, samples: int = 6) -> Path:
    """Write the HTML report of a prediction folder; returns the path of index.html (default folder:
    PRED_DIR/report). Raises FileNotFoundError when the folder or the scores file is missing."""
    inputs = load_inputs(pred_dir, scores_path, dataset, split)
    out = _prepare_out(inputs, out_dir)
    runs, run_notes = load_training_runs(inputs)
    title = f"hccepose report: {inputs.pred_dir.resolve().name}"
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    body = [
        f"<h1>{esc(title)}</h1>",
        f"<p>Predictions: {esc(inputs.pred_dir)}<br>Dataset: {esc(inputs.dataset or '–')}, split "
        f"{esc(inputs.split or '–')}<br>Written {esc(now)}</p>",
        *(w for w in (undertrained_warning(r) for r in runs) if w),
        *(note(n) for n in inputs.notes),
        section_run(inputs),
        section_training(inputs, out, runs, run_notes),
        section_scores(inputs.scores),
        section_visibility(inputs.scores),
        section_curves(inputs.scores, out),
        section_samples(inputs, out, samples),
        section_timings(inputs.timings),
    ]
    page = ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{esc(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
            + "\n".join(body) + "\n</body>\n</html>\n")
    index = out / "index.html"
    atomic_write_text(index, page)
    return index
