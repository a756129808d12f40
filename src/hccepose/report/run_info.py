"""The report's run section (run.json, the evaluation's meta, the GT-oracle warning) and timings section."""

from __future__ import annotations

import json

from hccepose.report.html import esc, fmt, note, table, warn
from hccepose.report.inputs import ReportInputs

ORACLE_SOURCE = "gt-oracle"
STAGE_ORDER = ("crop", "network", "decode", "pnp", "depth", "image")


def is_oracle(inputs: ReportInputs) -> bool:
    """True when the boxes came from the GT (run.json's detections, or any estimate's source)."""
    det = (inputs.run or {}).get("detections")
    names = [det] if isinstance(det, str) else list(det.values()) if isinstance(det, dict) else []
    if any(isinstance(n, str) and ORACLE_SOURCE in n for n in names):
        return True
    return any(e.get("source") == ORACLE_SOURCE for e in inputs.estimates or [])


def modality_text(run: dict | None) -> str:
    """Which images the poses came from: RGB, or RGB-D with the count of estimates that kept their RGB pose."""
    modality = (run or {}).get("modality")
    if modality == "rgbd":
        n = (run or {}).get("depth_fallbacks", 0)
        return (f"RGB-D: poses from the RGB image and the depth image (predict with depth); {n} estimate(s) fell "
                f"back to their RGB pose (estimates.jsonl's depth_fallback says why)")
    if modality == "rgb":
        return "RGB only (no depth image used)"
    return "RGB only (run.json names no modality: a prediction from before predict took depth images)"


def _fields(block: dict) -> list[list[str]]:
    return [[k, v if isinstance(v, str) else json.dumps(v)] for k, v in block.items()]


def section_run(inputs: ReportInputs) -> str:
    """run.json and the scores' meta as tables, with the oracle warning first."""
    out = ["<h2>Run</h2>"]
    if is_oracle(inputs):
        out.append(warn("<b>GT-oracle boxes.</b> The 2D boxes given to the pose estimator are the ground-truth "
                        "visible boxes (scene_gt_info bbox_visib), not detections: these scores measure pose "
                        "estimation given perfect detection, not a full detection + pose pipeline."))
    out.append(f"<p><b>Modality:</b> {esc(modality_text(inputs.run))}</p>")
    if inputs.run is None:
        out.append(note("no run.json in the prediction folder: run metadata left out"))
    else:
        out.append(table(["field", "value"], _fields(inputs.run), key_columns=2))
    meta = inputs.scores.get("meta")
    if isinstance(meta, dict):
        out.append("<p>Evaluation:</p>")
        out.append(table(["field", "value"], _fields(meta), key_columns=2))
    out.append(f"<p>Scores file: {esc(inputs.scores_path)}</p>")
    return "\n".join(out)


def section_timings(timings: dict | None) -> str:
    """Median and mean milliseconds per stage, then the counts."""
    out = ["<h2>Timings</h2>"]
    if timings is None:
        out.append(note("no timings.json in the prediction folder."))
        return "\n".join(out)
    stages = [k for k, v in timings.items() if isinstance(v, dict)]
    stages.sort(key=lambda s: (STAGE_ORDER.index(s) if s in STAGE_ORDER else len(STAGE_ORDER), s))
    rows = [[s, fmt(timings[s].get("median_ms"), 2), fmt(timings[s].get("mean_ms"), 2)] for s in stages]
    out.append(table(["stage", "median (ms)", "mean (ms)"], rows))
    counts = [[k, fmt(v)] for k, v in timings.items() if not isinstance(v, dict)]
    if counts:
        out.append(table(["count", "value"], counts))
    out.append(note("crop/network/decode/pnp/depth: per estimate (the network time of a batch shared by its "
                    "detections); image: wall time per image, reading included."))
    return "\n".join(out)
