"""The report's training section: for each training run whose checkpoints predict used (run.json's
``checkpoints``: run directories, or .pt files in one), what its ``metrics.jsonl`` says: steps, wall time, why
it stopped (the ``end`` record; older runs have none), the decode levels chosen, the thread record, and curves
of the losses, the validation metrics, the learning rate and the throughput against steps. A run of fewer than
:data:`FEW_STEPS` steps gets a warning: its scores measure an undertrained network."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hccepose.report.figures import new_figure, save_figure
from hccepose.report.html import esc, fmt, img, note, table, warn
from hccepose.report.inputs import ReportInputs

#: below this many steps a run is flagged as undertrained
FEW_STEPS = 500
LOSS_KEYS = (("loss", "total"), ("mask_loss", "mask"), ("code_loss", "code"))
#: validation metrics plotted when present (all in [0, 1]); others in [0, 1] follow
VAL_KEYS = ("add_s", "coord_5", "mask_iou", "bit_acc")
VAL_SKIP = ("step", "kind", "loss", "instances", "score")


@dataclass
class TrainingRun:
    """One run directory's metrics.jsonl, split by record kind."""

    checkpoint: str
    run_dir: Path
    train: list[dict] = field(default_factory=list)
    val: list[dict] = field(default_factory=list)
    decode_levels: dict | None = None
    end: dict | None = None
    bad_lines: int = 0

    @property
    def steps(self) -> int | None:
        """Steps made: the end record's (``steps``, or its ``step``), else the last logged step."""
        for key in ("steps", "step"):
            if self.end is not None and _number(self.end.get(key)) is not None:
                return int(self.end[key])
        logged = [r["step"] for r in self.train + self.val if _number(r.get("step")) is not None]
        return int(max(logged)) if logged else None

    @property
    def seconds(self) -> float | None:
        """Wall time: the end record's, else the last train record's elapsed time."""
        if self.end is not None and _number(self.end.get("seconds")) is not None:
            return float(self.end["seconds"])
        elapsed = [_number(r.get("elapsed_s")) for r in self.train]
        elapsed = [e for e in elapsed if e is not None]
        return max(elapsed) if elapsed else None

    @property
    def status(self) -> str:
        """Why it stopped: the end record's status, else ``unknown (older run)``."""
        status = (self.end or {}).get("status")
        return str(status) if status else "unknown (older run)"

    @property
    def steps_per_s(self) -> float | None:
        steps, seconds = self.steps, self.seconds
        return steps / seconds if steps is not None and seconds else None


def _number(value: object) -> float | None:
    """A finite int/float (not bool), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def run_directory(checkpoint: str, pred_dir: Path) -> Path | None:
    """The run directory of a run.json checkpoint entry (the folder itself, or a .pt file's folder), as given
    (relative to the working folder) or relative to the prediction folder's parent; None when not found."""
    path = Path(checkpoint)
    candidates = [path] if path.is_absolute() else [path, pred_dir.parent / path, pred_dir / path]
    for candidate in candidates:
        folder = candidate.parent if candidate.suffix == ".pt" else candidate
        if (folder / "metrics.jsonl").is_file():
            return folder
    return None


def read_metrics(checkpoint: str, run_dir: Path) -> TrainingRun:
    """metrics.jsonl of a run; lines that are not JSON objects (a run killed mid-write) are counted, skipped."""
    run = TrainingRun(checkpoint, run_dir)
    for line in (run_dir / "metrics.jsonl").read_text().splitlines():
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            run.bad_lines += 1
            continue
        if not isinstance(record, dict):
            run.bad_lines += 1
            continue
        kind = record.get("kind")
        if kind == "train":
            run.train.append(record)
        elif kind == "val":
            run.val.append(record)
        elif kind == "decode_levels":
            run.decode_levels = record
        elif kind == "end":
            run.end = record
    return run


def load_training_runs(inputs: ReportInputs) -> tuple[list[TrainingRun], list[str]]:
    """The training runs of run.json's checkpoints (each run directory once) and notes on those not found."""
    entries = (inputs.run or {}).get("checkpoints")
    entries = [entries] if isinstance(entries, str) else entries if isinstance(entries, list) else []
    runs, notes, seen = [], [], set()
    for entry in (str(e) for e in entries):
        run_dir = run_directory(entry, inputs.pred_dir)
        if run_dir is None:
            notes.append(f"checkpoint {entry}: no metrics.jsonl in its run directory (not found from here)")
            continue
        key = run_dir.resolve()
        if key not in seen:
            seen.add(key)
            try:
                runs.append(read_metrics(entry, run_dir))
            except OSError as exc:
                notes.append(f"{run_dir / 'metrics.jsonl'}: unreadable ({exc})")
    return runs, notes


def undertrained_warning(run: TrainingRun) -> str | None:
    """The warning of a run that stopped after fewer than FEW_STEPS steps (HTML), or None."""
    steps = run.steps
    if steps is None or steps >= FEW_STEPS:
        return None
    rate = run.steps_per_s
    speed = f" ({rate:.2f} steps/s over {run.seconds / 60:.1f} min, stopped: {run.status})" if rate else ""
    return warn(f"<b>Undertrained network.</b> Training run {esc(run.run_dir)} made only {steps} steps{esc(speed)}: "
                f"the scores in this report reflect a network that has barely started to learn, not what the "
                f"method reaches. Train longer (more iterations or minutes) or faster (fewer threads on a busy "
                f"machine, a GPU).")


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "–"
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min ({seconds:.0f} s)"


def _series(records: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    pairs = [(_number(r.get("step")), _number(r.get(key))) for r in records]
    pairs = [(s, v) for s, v in pairs if s is not None and v is not None]
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


def _val_keys(val: list[dict]) -> list[str]:
    present = {k for r in val for k, v in r.items() if _number(v) is not None and k not in VAL_SKIP}
    extra = sorted(k for k in present - set(VAL_KEYS) if not k.startswith("coord_")
                   and all(0.0 <= (_number(r.get(k)) or 0.0) <= 1.0 for r in val))
    return [k for k in VAL_KEYS if k in present] + extra


def _panel(ax, title: str, xlabel: str = "step") -> None:
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel)
    ax.grid(alpha=0.3)


def plot_training(run: TrainingRun, path: Path) -> Path | None:
    """A 2x2 figure against steps: train losses (and validation loss), validation metrics, learning rate,
    samples/s; None when the run logged no train record."""
    if not run.train:
        return None
    fig = new_figure(10, 7)
    ax = fig.add_subplot(2, 2, 1)
    for key, label in LOSS_KEYS:
        x, y = _series(run.train, key)
        if len(x):
            ax.plot(x, y, label=label)
    x, y = _series(run.val, "loss")
    if len(x):
        ax.plot(x, y, color="k", linestyle="dashed", marker="o", markersize=3, label="validation total")
    _panel(ax, "loss")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(2, 2, 2)
    for key in _val_keys(run.val):
        x, y = _series(run.val, key)
        ax.plot(x, y, marker="o", markersize=3, label=key)
    _panel(ax, "validation")
    ax.set_ylim(-0.02, 1.02)
    if run.val:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no validation records", ha="center", va="center", transform=ax.transAxes)
    for i, (key, title) in enumerate((("lr", "learning rate"), ("samples_per_s", "samples/s"))):
        ax = fig.add_subplot(2, 2, 3 + i)
        x, y = _series(run.train, key)
        ax.plot(x, y)
        _panel(ax, title)
        ax.set_ylim(bottom=0)
    x, y = _series(run.train, "threads")
    if len(x):  # the thread count in use, on the throughput panel
        twin = ax.twinx()
        twin.step(x, y, "r-", where="post", alpha=0.6)
        twin.set_ylabel("threads", color="r")
        twin.set_ylim(0, max(y.max(), 1) + 1)
    fig.tight_layout()
    return save_figure(fig, path)


def _summary_rows(run: TrainingRun) -> list[list[str]]:
    lrs = _series(run.train, "lr")[1]
    rates = _series(run.train, "samples_per_s")[1]
    levels = (run.decode_levels or {}).get("decode_levels")
    final = run.train[-1] if run.train else {}
    rows = [
        ["run directory", str(run.run_dir)], ["checkpoint (run.json)", run.checkpoint],
        ["steps", fmt(run.steps)], ["wall time", _duration(run.seconds)],
        ["steps/s", fmt(run.steps_per_s, 2)], ["stopped because", run.status],
        ["decode levels chosen", fmt(levels) if levels is not None else "– (no decode_levels record)"],
        ["final train loss (total / mask / code)", " / ".join(fmt(final.get(k)) for k, _ in LOSS_KEYS)],
        ["learning rate (peak / last)", f"{fmt(lrs.max(), 6)} / {fmt(lrs[-1], 6)}" if len(lrs) else "–"],
        ["samples/s (median / last)", f"{fmt(float(np.median(rates)), 1)} / {fmt(rates[-1], 1)}" if len(rates)
         else "–"],
    ]
    if run.val:
        last = run.val[-1]
        rows.append([f"last validation (step {fmt(last.get('step'))})",
                     ", ".join(f"{k} {fmt(last.get(k))}" for k in _val_keys(run.val))])
    return rows


def _threads_table(end: dict | None) -> str:
    threads = (end or {}).get("threads")
    if not isinstance(threads, dict) or not threads:
        return note("no thread record (written by newer training runs in their end record).")
    rows = [[str(k), v if isinstance(v, str) else json.dumps(v)] for k, v in threads.items()]
    return "<p>Threads:</p>" + table(["field", "value"], rows, key_columns=2)


def section_training(inputs: ReportInputs, out_dir: Path, runs: list[TrainingRun] | None = None,
                     notes: list[str] | None = None) -> str:
    """One block per training run: the warning when undertrained, the summary, threads, the curves."""
    out = ["<h2>Training</h2>"]
    if runs is None:
        runs, notes = load_training_runs(inputs)
    out += [note(n) for n in notes or []]
    if not runs:
        out.append(note("no training run found (run.json's checkpoints have no metrics.jsonl beside them)."))
        return "\n".join(out)
    for i, run in enumerate(runs):
        out.append(f"<h3>{esc(run.run_dir.name or run.run_dir)}</h3>")
        warning = undertrained_warning(run)
        if warning:
            out.append(warning)
        if run.end is None:
            out.append(note("no end record in metrics.jsonl (an older or interrupted run): steps and wall time "
                            "are the last logged ones."))
        if run.bad_lines:
            out.append(note(f"{run.bad_lines} line(s) of metrics.jsonl were not JSON objects and were skipped."))
        out.append(table(["", ""], _summary_rows(run), key_columns=2))
        out.append(_threads_table(run.end))
        path = plot_training(run, out_dir / f"training_{i:02d}.png")
        out.append(img(path.name, "training curves") if path else note("no train records: no curves."))
    return "\n".join(out)
