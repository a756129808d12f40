"""Argument checks shared by the subcommands, run before any expensive work (argparse ``type=`` functions
raise ``argparse.ArgumentTypeError``, so a bad value is one line naming the argument)."""

from __future__ import annotations

import argparse

from hccepose.core.devices import check_device  # noqa: F401 (re-exported for the subcommands)


def _number(text: str, kind: type) -> int | float:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") \
            from None
    if kind is float and value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    value = int(_number(text, int))
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def non_negative_int(text: str) -> int:
    """An integer >= 0."""
    value = int(_number(text, int))
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {value}")
    return value


def fraction(text: str) -> float:
    """A number in [0, 1]."""
    value = float(_number(text, float))
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {value}")
    return value


def print_written(**paths: object) -> None:
    """The paths a command wrote, one ``wrote NAME: PATH`` line each (None left out), printed at its end so that
    a user (and the docs) can take the real names from there."""
    for name, path in paths.items():
        if path is not None:
            print(f"wrote {name.replace('_', ' ')}: {path}")
