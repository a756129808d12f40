"""The architecture's rules that a reviewer would otherwise have to remember: only ``cli/`` speaks in flags, every
setting of a subcommand's record has its flag, and prediction stays in small parts."""

from __future__ import annotations

import argparse
import ast
import importlib
import re
from pathlib import Path

import pytest

from hccepose.cli.flags import flag_name
from hccepose.config import leaves

SRC = Path(__file__).resolve().parents[1] / "src" / "hccepose"

#: a command-line flag inside a string: two dashes, then a letter (not a markdown rule "|---|" or a style "k--")
FLAG = re.compile(r"(?<![-\w])--[a-z]")


def _docstrings(tree: ast.AST) -> set[int]:
    """ids of the docstring nodes of a module, its classes and functions."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value,
                                                                                                   str):
                out.add(id(first.value))
    return out


def flag_talk(path: Path) -> list[str]:
    """'line: text' of every string literal (docstrings aside) naming a flag, and every argparse import."""
    tree = ast.parse(path.read_text(), filename=str(path))
    docs = _docstrings(tree)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            if FLAG.search(node.value) or "argparse" in node.value:
                found.append(f"{node.lineno}: {node.value[:80]!r}")
        elif isinstance(node, ast.Import) and any(a.name.split(".")[0] == "argparse" for a in node.names):
            found.append(f"{node.lineno}: import argparse")
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "argparse":
            found.append(f"{node.lineno}: from argparse import ...")
    return found


def test_the_flag_checker_sees_flags_and_not_rules(tmp_path):
    """The checker itself: a flag in a message and an argparse import are found; a docstring, a markdown table
    rule and a matplotlib style are not."""
    f = tmp_path / "m.py"
    f.write_text('"""Use --out here."""\nimport argparse\nA = "|---|---:|"\nB = "k--"\n'
                 'def g():\n    """--x in a docstring."""\n    raise ValueError("--min-score must be >= 0")\n')
    assert [line.split(":")[0] for line in flag_talk(f)] == ["2", "7"]


def test_only_cli_speaks_in_flags():
    """Library code names fields (ConfigError(field=...)); the CLI alone turns them into --flags."""
    offenders = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC)
        if rel.parts[0] == "cli":
            continue
        offenders += [f"{rel}:{hit}" for hit in flag_talk(path)]
    assert not offenders, "flag text outside cli/:\n" + "\n".join(offenders)


#: (subcommand argv prefix, "module:Record") of every subcommand whose flags are generated from a settings record
RECORDS = [
    (["train"], "hccepose.train.config:TrainConfig"),
    (["predict"], "hccepose.inference.config:PredictConfig"),
    (["synth"], "hccepose.synth.generate:SynthConfig"),
    (["demo"], "hccepose.demo:DemoConfig"),
    (["ablate"], "hccepose.ablate.runner:AblationConfig"),
    (["detector", "train"], "hccepose.train.config:DetectorTrainConfig"),
    (["track"], "hccepose.inference.track_run:TrackConfig"),
]


def _record(spec: str) -> type:
    module, name = spec.split(":")
    return getattr(importlib.import_module(module), name)


def _subcommand_flags(argv: list[str]) -> set[str]:
    """Every option string of ``hccepose ARGV`` (the subcommand's parser as cli.main builds it)."""
    from hccepose.cli import COMMANDS

    parser = argparse.ArgumentParser()
    importlib.import_module(COMMANDS[argv[0]][0]).add_arguments(parser)
    actions = parser._actions
    for word in argv[1:]:  # nested subcommands (detector train)
        sub = next(a for a in actions if isinstance(a, argparse._SubParsersAction))
        actions = sub.choices[word]._actions
    return {opt for action in actions for opt in action.option_strings}


@pytest.mark.parametrize(("argv", "spec"), RECORDS, ids=[" ".join(a) for a, _ in RECORDS])
def test_every_setting_has_its_flag(argv, spec):
    """A field of a subcommand's record that the command line cannot set is a setting nobody can reach."""
    cls = _record(spec)
    flags = _subcommand_flags(argv)
    missing = [path for path, f, _ in leaves(cls) if f.metadata.get("flag", True) and flag_name(path) not in flags]
    assert not missing, f"hccepose {' '.join(argv)}: fields of {cls.__name__} without a flag: {missing}"


def _function_lengths(path: Path) -> list[tuple[str, int]]:
    tree = ast.parse(path.read_text())
    return [(node.name, node.end_lineno - node.lineno + 1) for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))]


def test_inference_stays_in_small_parts():
    """No module of inference/ over ~400 lines and no function there over ~50 (docstring included)."""
    long_modules, long_functions = [], []
    for path in sorted((SRC / "inference").glob("*.py")):
        lines = len(path.read_text().splitlines())
        if lines > 420:
            long_modules.append(f"{path.name}: {lines} lines")
        long_functions += [f"{path.name}:{name}: {n} lines" for name, n in _function_lengths(path) if n > 55]
    assert not long_modules and not long_functions, long_modules + long_functions
