"""Matplotlib figures without a display (the Agg canvas), written atomically as PNG."""

from __future__ import annotations

from pathlib import Path

from hccepose.core.io import atomic_write

DPI = 90


def new_figure(width_in: float, height_in: float, dpi: int = DPI):
    """A matplotlib Figure on an Agg canvas (no pyplot state, no window)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` as a PNG at ``path`` (atomically, creating the folder); returns the path."""
    atomic_write(Path(path), lambda tmp: fig.savefig(tmp, format="png"))
    return Path(path)
