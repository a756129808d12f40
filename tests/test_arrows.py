"""Import arrows of the training / model / inference floors, read from the source (lazy imports inside
functions included): data stands below config, model and train; model below bop, data, train and inference;
the Estimator below train and data (it reads checkpoints through hccepose.model.checkpoint)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import hccepose

SRC = Path(hccepose.__file__).parent

FORBIDDEN = {
    "data": ("hccepose.config", "hccepose.model", "hccepose.train", "hccepose.inference"),
    "model": ("hccepose.config", "hccepose.bop", "hccepose.data", "hccepose.train", "hccepose.inference"),
    "inference/estimator.py": ("hccepose.train", "hccepose.data", "hccepose.evaluate"),
    "inference/__init__.py": ("hccepose.train", "hccepose.data", "hccepose.evaluate"),
    "core": ("hccepose.bop", "hccepose.model", "hccepose.data", "hccepose.train", "hccepose.inference",
             "hccepose.render", "hccepose.config"),
}


def imported_modules(path: Path) -> set[str]:
    """Every module an ``import`` / ``from ... import`` anywhere in the file names (absolute imports)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("floor", sorted(FORBIDDEN))
def test_no_import_against_the_arrows(floor):
    where = SRC / floor
    files = sorted(where.rglob("*.py")) if where.is_dir() else [where]
    assert files
    bad = [f"{f.relative_to(SRC)} imports {m}" for f in files for m in sorted(imported_modules(f))
           if any(m == x or m.startswith(x + ".") for x in FORBIDDEN[floor])]
    assert not bad, bad


def test_the_reader_sees_lazy_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def g():\n    from hccepose.train.loop import train\n    import hccepose.data\n")
    assert imported_modules(f) == {"hccepose.train.loop", "hccepose.data"}
