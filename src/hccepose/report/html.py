"""Small HTML helpers of the report page (every value escaped here) and its style sheet."""

from __future__ import annotations

import html
import math

CSS = """
body { font-family: sans-serif; margin: 1.5em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; margin-top: 1.6em; }
h3 { font-size: 1.05em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: right; }
th { background: #f0f0f0; } td.key, th.key { text-align: left; }
.note { color: #555; font-style: italic; }
.warn { background: #fff3cd; border: 1px solid #e0b000; padding: 0.6em; }
.sample { border: 1px solid #ddd; padding: 0.5em; margin: 0.6em 0; }
.sample img { margin: 2px; vertical-align: top; max-width: 100%; }
.big { font-size: 1.3em; font-weight: bold; }
"""


def esc(value: object) -> str:
    """``value`` as text, HTML-escaped (quotes included)."""
    return html.escape(str(value), quote=True)


def get(block: dict | None, path: tuple[str, ...]):
    """``block[path[0]][path[1]]...``, or None where a key is missing."""
    value = block
    for key in path:
        if not isinstance(value, dict) or key not in value:
            return None
        value = value[key]
    return value


def fmt(value: object, digits: int = 3) -> str:
    """A table cell: floats to ``digits`` decimals, None and non-finite numbers as an en dash."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "–" if not math.isfinite(value) else f"{value:.{digits}f}"
    return str(value)


def table(header: list[str], rows: list[list[str]], key_columns: int = 1) -> str:
    """An HTML table; cells are escaped here; the first ``key_columns`` columns are left-aligned."""
    def row(cells: list[str], tag: str) -> str:
        return "<tr>" + "".join(
            f'<{tag}{" class=key" if i < key_columns else ""}>{esc(c)}</{tag}>' for i, c in enumerate(cells)
        ) + "</tr>"

    return "<table>" + row(header, "th") + "".join(row(r, "td") for r in rows) + "</table>"


def note(text: str) -> str:
    """A grey italic remark."""
    return f'<p class="note">{esc(text)}</p>'


def warn(html_text: str) -> str:
    """A yellow warning box; ``html_text`` is inserted as it is (escape its values before)."""
    return f'<p class="warn">{html_text}</p>'


def img(rel: str, alt: str) -> str:
    """An image by its path relative to the page."""
    return f'<img src="{esc(rel)}" alt="{esc(alt)}">'


def per_object_value(run: dict, key: str, obj_id: int, default):
    """run.json's scheme/levels: one value, or a dict by object id (JSON keys are strings)."""
    value = run.get(key, default)
    if isinstance(value, dict):
        value = value.get(str(obj_id), value.get(obj_id, default))
    return default if value is None else value
