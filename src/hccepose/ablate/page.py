"""The ablation's HTML page (``OUT/report/index.html``): per study a plot of the arms' means with their 95 %
intervals (ADD(-S) and AR), the table of arms beside the paper's numbers, and the paired differences."""

from __future__ import annotations

from pathlib import Path

from hccepose.core.io import atomic_write_text
from hccepose.report.figures import new_figure, save_figure
from hccepose.report.html import CSS, esc, note, table

METRIC_COLOURS = {"add_s": "#1f77b4", "ar": "#d62728"}


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.1f}"


def study_figure(block: dict, metrics: dict[str, str], path: Path) -> Path:
    """Means with their intervals per arm, one marker per metric; the seeds' scores as dots."""
    rows = [r for r in block["arms"] if r["add_s"] is not None]
    fig = new_figure(max(4.0, 0.9 * len(rows) + 1.5), 3.2)
    ax = fig.add_subplot(1, 1, 1)
    for k, (metric, label) in enumerate(metrics.items()):
        offset = (k - (len(metrics) - 1) / 2) * 0.18
        for i, r in enumerate(rows):
            m = r[metric]
            lo, hi = m["ci95"]
            ax.errorbar([i + offset], [100 * m["mean"]], yerr=[[100 * (m["mean"] - lo)], [100 * (hi - m["mean"])]],
                        fmt="o", color=METRIC_COLOURS.get(metric), capsize=3, label=label if i == 0 else None)
            ax.plot([i + offset] * len(m["per_seed"]), [100 * v for v in m["per_seed"]], ".", color="#888",
                    markersize=3)
    ax.set_xticks(range(len(rows)))
    ax.set_xticklabels([r["name"] for r in rows], fontsize=8)
    ax.set_ylabel("% (95 % interval)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return save_figure(fig, path)


def write_page(summary: dict, out_dir: str | Path) -> Path:
    """Write the page and its figures into ``out_dir``; returns the page's path."""
    out_dir = Path(out_dir)
    s = summary["settings"]
    steps = "given networks" if summary["iterations"] is None else f"{summary['iterations']} steps per network"
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>hccepose ablation</title>"
             f"<style>{CSS}</style></head><body><h1>Ablation</h1>",
             note(f"dataset {s['dataset']}, object {s['obj_id']}, split {s['split']} ({summary['instances']} "
                  f"instances), seeds {summary['seeds']}, {steps}. Means over seeds and instances with 95 % "
                  f"bootstrap intervals over both; grey dots: the seeds.")]
    if not summary["complete"]:
        parts.append(f"<p class='warn'>Incomplete: {esc(len(summary['missing']))} arm-seeds missing.</p>")
    for study, block in summary["studies"].items():
        parts.append(f"<h2>{esc(study)}</h2>" + note(f"paper: {block['paper_metric']}"))
        if any(r["add_s"] is not None for r in block["arms"]):
            study_figure(block, summary["metrics"], out_dir / f"{study}.png")
            parts.append(f'<img src="{esc(study)}.png" alt="{esc(study)}">')
        rows = []
        for r in block["arms"]:
            cells = [r["name"], "–" if r["paper"] is None else f"{r['paper']:.2f}"]
            for metric in ("add_s", "ar"):
                m = r[metric]
                cells += ["–", "–"] if m is None else [
                    f"{_pct(m['mean'])} [{_pct(m['ci95'][0])}, {_pct(m['ci95'][1])}]", _pct(m["std_seeds"])]
            rows.append(cells)
        for nr in block["not_run"]:
            rows.append([nr["name"], f"{nr['paper']:.2f}", f"not run: {nr['why']}", "", "", ""])
        parts.append(table(["arm", "paper", "ADD(-S) [95 % CI]", "± seeds", "AR [95 % CI]", "± seeds"], rows))
        diffs = []
        for c in block["comparisons"]:
            a, b = c["a"].split("/", 1)[1], c["b"].split("/", 1)[1]
            cell = []
            for metric in ("add_s", "ar"):
                m = c[metric]
                cell += [f"{100 * m['diff']:+.1f} [{100 * m['ci95'][0]:+.1f}, {100 * m['ci95'][1]:+.1f}]",
                         m["verdict"]]
            diffs.append([f"{a} − {b}", "–" if c["paper_diff"] is None else f"{c['paper_diff']:+.2f}", *cell])
        if diffs:
            parts.append(table(["a − b", "paper", "ADD(-S) [95 % CI]", "verdict", "AR [95 % CI]", "verdict"], diffs))
    parts.append("</body></html>")
    out_dir.mkdir(parents=True, exist_ok=True)
    page = out_dir / "index.html"
    atomic_write_text(page, "\n".join(parts))
    return page
