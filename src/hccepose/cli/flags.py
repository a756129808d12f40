"""Command-line flags generated from a settings class: one flag per leaf setting, so none can miss its flag; and
the one place a setting's field name becomes its flag (:func:`flag_name`, used to render a ConfigError)."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import types
import typing
from typing import Any

from hccepose.config import leaves


def flag_name(path: str) -> str:
    """The command-line flag of a leaf setting: its leaf name with dashes (``optim.batch_size`` -> ``--batch-size``)."""
    return "--" + path.split(".")[-1].replace("_", "-")


def command_text(command: str, settings: dict[str, Any]) -> str:
    """The command line ``hccepose COMMAND --flag value ...`` that gives ``settings`` ({field: value}; a bool
    as ``--x`` / ``--no-x``, a list as its items, None left out)."""
    parts = ["hccepose", command]
    for name, value in settings.items():
        if value is None:
            continue
        flag = flag_name(name)
        if isinstance(value, bool):
            parts.append(flag if value else "--no-" + flag[2:])
        elif isinstance(value, (list, tuple)):
            parts += [flag, *(shlex.quote(str(v)) for v in _flat(value))]
        else:
            parts += [flag, shlex.quote(str(value))]
    return " ".join(parts)


def _flat(values: Any) -> list:
    return [x for v in values for x in (_flat(v) if isinstance(v, (list, tuple)) else [v])]


def add_arguments(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = ()) -> list[str]:
    """Add a flag for every leaf setting of ``cls`` (except ``skip`` and ``flag=False`` ones), grouped by section,
    each defaulting to None so that only the flags given override a config file (a field without a default is a
    required flag). Returns the leaf paths."""
    added = []
    groups: dict[str, argparse._ArgumentGroup] = {}
    for path, f, hint in leaves(cls):
        meta = dict(f.metadata)
        leaf = path.split(".")[-1]
        if not meta.get("flag", True) or leaf in skip:
            continue
        section = path.split(".")[0] if "." in path else ""
        group = groups.setdefault(section, parser.add_argument_group(f"{section} settings") if section else parser)
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        default = None if required else f.default if f.default is not dataclasses.MISSING else f.default_factory()
        kwargs: dict[str, Any] = {"dest": leaf, "default": None,
                                  "help": meta.get("help", "") if required else f"{meta.get('help', '')} [{default}]"}
        if required:  # a field without a default: its flag must be given
            kwargs["required"] = True
        base = _base_type(hint)
        origin = typing.get_origin(base)
        if base is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif origin in (list, tuple):
            item, fixed = typing.get_args(base)[0], origin is tuple and typing.get_args(base)[-1] is not Ellipsis
            kwargs.update(type=item, nargs=len(typing.get_args(base)) if fixed else "+")  # tuple[int, ...]: "+"
        else:
            kwargs["type"] = base
        if meta.get("choices"):
            kwargs["choices"] = meta["choices"]
        group.add_argument(flag_name(path), **kwargs)
        added.append(path)
    return added


def _base_type(hint: Any) -> Any:
    """``X | None`` -> X."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0]
    return hint


def values_from_args(args: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The leaf settings given on the command line (flags left at None are not), by leaf name."""
    out = {}
    for path, _, _ in leaves(cls):
        leaf = path.split(".")[-1]
        value = getattr(args, leaf, None)
        if value is not None:
            out[leaf] = list(value) if isinstance(value, tuple) else value
    return out
