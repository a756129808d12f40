"""docs/INTERFACES.md cannot drift from the code: it must equal what docs/gen_interfaces.py writes from the modules'
docstrings, public names and signatures."""

from __future__ import annotations

import difflib
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_generator():
    spec = importlib.util.spec_from_file_location("gen_interfaces", ROOT / "docs" / "gen_interfaces.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_interfaces_page_matches_the_code():
    gen = load_generator()
    expected = gen.render()
    current = gen.OUT.read_text(encoding="utf-8")
    if current != expected:
        diff = "\n".join(list(difflib.unified_diff(current.splitlines(), expected.splitlines(), "docs/INTERFACES.md",
                                                   "generated", lineterm="", n=1))[:80])
        raise AssertionError(f"docs/INTERFACES.md is out of date; regenerate it with `{gen.REGENERATE}`\n{diff}")


def test_generator_lists_every_module():
    gen = load_generator()
    names = gen.module_names()
    assert "hccepose.pnp.solver" in names and "hccepose.inference.estimator" in names
    assert not any(part.startswith("_") for name in names for part in name.split("."))
    section = "\n".join(gen.module_section("hccepose.pnp.solver"))
    assert "`solve_pose(mask" in section and "0x" not in section
