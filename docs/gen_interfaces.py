"""Write docs/INTERFACES.md from the code: every module of ``hccepose`` with the first paragraph of its docstring,
its public names in source order, and each function's and class's signature with the first sentence of its
docstring. tests/test_interfaces.py checks that the file equals this script's output.

    python docs/gen_interfaces.py          # rewrite docs/INTERFACES.md
    python docs/gen_interfaces.py --check  # exit 1 when docs/INTERFACES.md differs from the code

Public names: ``__all__`` where a module has one, else the top-level functions, classes and UPPER_CASE constants
whose names do not start with "_". Names a module re-exports from another are listed by name only (their
signatures are under the module that defines them).
"""

from __future__ import annotations

import argparse
import ast
import difflib
import importlib
import inspect
import pkgutil
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "INTERFACES.md"
PACKAGE = "hccepose"
REGENERATE = "python docs/gen_interfaces.py"
MISSING = object()
#: words after which a full stop does not end the sentence
ABBREVIATIONS = {"e.g", "i.e", "sec", "eq", "eqs", "fig", "cf", "vs", "etc", "no"}

HEADER = f"""# Module interfaces

Generated from the code by `{REGENERATE}` (tests/test_interfaces.py checks that this page equals its output;
rerun it after changing a public name, a signature or a docstring's first sentence). docs/ARCHITECTURE.md
gives the floors and the conventions. Units: mm; poses `x_cam = R @ x + t`, R (3,3) float64, t (3,) float64;
images RGB uint8 HxWx3; masks bool HxW; pixel (i, j) = column i, row j has its centre at image point
(u, v) = (i, j).
"""


def module_names() -> list[str]:
    """Every module of the package except private ones (a dotted part starting with "_", ``__init__`` aside)."""
    package = importlib.import_module(PACKAGE)
    names = [PACKAGE]
    for info in pkgutil.walk_packages(package.__path__, PACKAGE + "."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return sorted(names)


def first_paragraph(doc: str | None) -> str:
    if not doc:
        return ""
    text = inspect.cleandoc(doc).split("\n\n")[0]
    return " ".join(text.split())


def first_sentence(doc: str | None, limit: int = 240) -> str:
    text = first_paragraph(doc)
    for match in re.finditer(r"\.(\s|$)", text):
        word = text[: match.start()].rsplit(" ", 1)[-1].lstrip("(")
        if word.lower() not in ABBREVIATIONS:
            text = text[: match.start() + 1]
            break
    return text if len(text) <= limit else text[: limit - 3].rstrip() + "..."


def clean(text: str) -> str:
    """A signature without what changes from run to run (object addresses)."""
    return re.sub(r" at 0x[0-9a-fA-F]+>", ">", text)


class _Annotation:
    """An annotation kept as the source text (``from __future__ import annotations``), shown without quotes."""

    def __init__(self, text: str):
        self.text = text

    def __repr__(self) -> str:
        return self.text


def _unquoted(annotation):
    return _Annotation(annotation) if isinstance(annotation, str) else annotation


def signature(obj, *, returns: bool = True) -> str:
    target = getattr(obj, "py_func", obj)  # numba dispatchers
    try:
        sig = inspect.signature(target)
    except (TypeError, ValueError):
        return "(...)"
    params = [p.replace(annotation=_unquoted(p.annotation)) for p in sig.parameters.values()]
    ret = _unquoted(sig.return_annotation) if returns else inspect.Signature.empty
    return clean(str(sig.replace(parameters=params, return_annotation=ret)))


def top_level_names(path: Path) -> list[str]:
    """The module's own top-level defs, classes and assigned names, in source order."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: list[str] = []
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.append(node.name)
        elif isinstance(node, ast.Assign):
            names += [t.id for t in node.targets if isinstance(t, ast.Name)]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.append(node.target.id)
    return list(dict.fromkeys(names))


def constant_text(name: str, value) -> str:
    simple = (bool, int, float, str, type(None))
    if isinstance(value, simple) or (isinstance(value, (tuple, frozenset)) and all(isinstance(v, simple)
                                                                                   for v in value)):
        text = repr(value)
        if len(text) <= 100:
            return f"`{name} = {text}`"
    return f"`{name}`: {type(value).__name__}"


def class_lines(cls) -> list[str]:
    bases = [b.__name__ for b in cls.__bases__ if b is not object]
    head = f"- class `{cls.__name__}{signature(cls, returns=False)}`"
    if bases:
        head += f" ({', '.join(bases)})"
    summary = first_sentence(cls.__doc__)
    lines = [head + (f": {summary}" if summary else "")]
    for name, member in cls.__dict__.items():
        if name.startswith("_"):
            continue
        if isinstance(member, property):
            lines.append(f"  - `.{name}` (property){': ' + s if (s := first_sentence(member.__doc__)) else ''}")
        elif isinstance(member, (staticmethod, classmethod)) or inspect.isfunction(member):
            func = member.__func__ if isinstance(member, (staticmethod, classmethod)) else member
            summary = first_sentence(func.__doc__)
            lines.append(f"  - `.{name}{signature(getattr(cls, name))}`{': ' + summary if summary else ''}")
    return lines


def module_section(name: str) -> list[str]:
    module = importlib.import_module(name)
    lines = [f"## {name}", ""]
    summary = first_paragraph(module.__doc__)
    if summary:
        lines += [summary, ""]
    path = Path(module.__file__)
    own = [n for n in top_level_names(path) if not n.startswith("_")]
    exported = getattr(module, "__all__", None)
    if exported is not None:
        public = [n for n in own if n in exported]
        reexports = [n for n in exported if n not in public]
    else:
        public = [n for n in own if inspect.isfunction(getattr(module, n, None))
                  or inspect.isclass(getattr(module, n, None)) or hasattr(getattr(module, n, None), "py_func")
                  or n.isupper()]
        reexports = []
    body: list[str] = []
    for n in public:
        obj = getattr(module, n, MISSING)
        if obj is MISSING:  # assigned only on some path (a conditional import, a del)
            continue
        if inspect.isclass(obj) and obj.__module__ == name:
            body += class_lines(obj)
        elif (inspect.isfunction(obj) or hasattr(obj, "py_func")) and getattr(obj, "__module__", name) == name:
            summary = first_sentence(obj.__doc__)
            body.append(f"- `{n}{signature(obj)}`{': ' + summary if summary else ''}")
        else:
            body.append(f"- {constant_text(n, obj)}")
    if reexports:
        body.append("- re-exports: " + ", ".join(f"`{n}`" for n in reexports))
    return lines + (body + [""] if body else [])


def render() -> str:
    lines = [HEADER]
    for name in module_names():
        lines += module_section(name)
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="exit 1 when docs/INTERFACES.md differs")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        current = OUT.read_text(encoding="utf-8") if OUT.exists() else ""
        if current != text:
            diff = difflib.unified_diff(current.splitlines(), text.splitlines(), "docs/INTERFACES.md", "generated",
                                        lineterm="", n=1)
            print("\n".join(list(diff)[:60]))
            print(f"docs/INTERFACES.md is out of date: run `{REGENERATE}`")
            return 1
        return 0
    OUT.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
