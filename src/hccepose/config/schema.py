"""The machinery of the settings classes: fields with help text and constraints (:func:`setting`), their leaves,
one validator, and one (de)serialiser that also reads the flat format of older files and checkpoints."""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import field
from typing import Any

from hccepose.core.errors import ConfigError


def setting(default: Any = dataclasses.MISSING, *, help: str, choices: tuple | None = None,  # noqa: A002
            min: float | None = None, max: float | None = None, above: float | None = None,  # noqa: A002
            default_factory: Any = dataclasses.MISSING, flag: bool = True) -> Any:
    """A dataclass field with its help text and constraints: ``choices``, ``min`` / ``max`` (inclusive),
    ``above`` (exclusive lower bound). ``flag=False`` keeps it out of the command line (a mapping, say)."""
    meta = {"help": help, "choices": choices, "min": min, "max": max, "above": above, "flag": flag}
    if default_factory is not dataclasses.MISSING:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


# ------------------------------------------------------------------------------------------ validation


def _is_section(tp: Any) -> bool:
    return dataclasses.is_dataclass(tp) and isinstance(tp, type)


def leaves(cls: type, prefix: str = "") -> list[tuple[str, dataclasses.Field, Any]]:
    """(dotted path, field, type hint) of every leaf setting of a config class, sections expanded."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if _is_section(hints[f.name]) and f.metadata.get("flag", True):  # flag=False: one opaque setting
            out += leaves(hints[f.name], f"{prefix}{f.name}.")
        else:
            out.append((prefix + f.name, f, hints[f.name]))
    return out


def _check_value(path: str, meta: dict, value: Any) -> None:
    if value is None:
        return
    if meta.get("choices") and value not in meta["choices"]:
        raise ConfigError(f"must be one of {meta['choices']}, got {value!r}", field=path)
    values = value if isinstance(value, (list, tuple)) else [value]
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        if meta.get("min") is not None and v < meta["min"]:
            raise ConfigError(f"must be >= {meta['min']}, got {value!r}", field=path)
        if meta.get("max") is not None and v > meta["max"]:
            raise ConfigError(f"must be <= {meta['max']}, got {value!r}", field=path)
        if meta.get("above") is not None and not v > meta["above"]:
            raise ConfigError(f"must be > {meta['above']}, got {value!r}", field=path)


def check_fields(cfg: Any, prefix: str = "") -> None:
    """Check every leaf of ``cfg`` (sections included) against its field's constraints; ConfigError naming the
    setting."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            check_fields(value, f"{prefix}{f.name}.")
        else:
            _check_value(prefix + f.name, dict(f.metadata), value)


def validate(cfg: Any, prefix: str = "") -> None:
    """Check every leaf of ``cfg`` against its field's metadata (:func:`check_fields`); a record calls this first
    in its ``__post_init__``, then applies its own rules between fields."""
    check_fields(cfg, prefix)


# ------------------------------------------------------------------------------------------ (de)serialise


def to_dict(cfg: Any) -> dict[str, Any]:
    """A (nested) dataclass as a plain dict of JSON types."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check/convert one value against a type hint (the small subset the configs use)."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            if type(None) in args:
                return None
            raise ConfigError(f"{where}: must not be null")
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{where}: bad value {value!r}")
    if hint is Any:
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if isinstance(value, bool) or not isinstance(value, (str, int)):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return str(value)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{where}: expected {len(args)} values, got {value!r}")
            return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        item = args[0] if args else Any
        out = [_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return dict(value)
    raise ConfigError(f"{where}: unsupported field type {hint!r}")


#: keys of the flat format (before the sections) whose leaf has another name now
_RENAMED = {"network": "overrides"}


def nest(cls: type, data: dict[str, Any], source: str = "config") -> dict[str, Any]:
    """A mapping in the sectioned form: section keys stay, every other key moves to the section whose leaf has
    that name (the flat format of older configs and checkpoints). Unknown keys raise ConfigError."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of settings, got {type(data).__name__}")
    upgrade = getattr(cls, "upgrade", None)
    data = upgrade(data) if upgrade is not None else dict(data)
    hints = typing.get_type_hints(cls)
    sections = {name for name, hint in hints.items() if _is_section(hint)}
    owner = {path.split(".")[-1]: path.split(".")[0] for path, _, _ in leaves(cls) if "." in path}
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key in sections and isinstance(value, dict) and _looks_sectioned(hints[key], value):
            out.setdefault(key, {}).update(value)
        elif _RENAMED.get(key) in owner or key in owner:
            leaf = _RENAMED.get(key, key) if key not in owner else key
            out.setdefault(owner[leaf], {})[leaf] = value
        elif key in hints:
            out[key] = value
        else:
            known = sorted(set(owner) | set(hints))
            raise ConfigError(f"{source}: unknown setting {key!r} for {cls.__name__}; known: {known}")
    return out


def _looks_sectioned(section: type, value: dict) -> bool:
    """A section's mapping (its keys are the section's fields), not a flat key that shares the section's name."""
    names = {f.name for f in dataclasses.fields(section)}
    return set(value) <= names


def merge(data: dict[str, Any], changes: dict[str, Any]) -> dict[str, Any]:
    """``data`` (sectioned) with leaf ``changes`` given by leaf name or by section mapping."""
    out = json.loads(json.dumps(data))
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):  # a section: merged, leaf by leaf
            out[key].update(value)
            continue
        for section in out.values():
            if isinstance(section, dict) and key in section:
                section[key] = value
                break
        else:
            out[key] = value
    return out


def from_dict(cls: type, data: dict[str, Any], source: str = "config") -> Any:
    """Build config class ``cls`` from a mapping (sectioned or flat); unknown keys and wrong types raise
    ConfigError naming them."""
    hints = typing.get_type_hints(cls)
    if any(_is_section(h) for h in hints.values()):
        data = nest(cls, data, source)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{source}: unknown setting(s) {unknown} for {cls.__name__}; known: {sorted(names)}")
    kwargs = {}
    for k, v in data.items():
        if _is_section(hints[k]):
            kwargs[k] = _build_section(hints[k], v, f"{source}: {k}")
        else:
            kwargs[k] = _coerce(v, hints[k], f"{source}: {k}")
    try:
        return cls(**kwargs)
    except ConfigError as e:
        if e.source is not None:
            raise
        raise ConfigError(e.message, field=e.field, source=source) from e


def _build_section(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(data) - set(hints))
    if unknown:
        raise ConfigError(f"{where}: unknown setting(s) {unknown}; known: {sorted(hints)}")
    return cls(**{k: _coerce(v, hints[k], f"{where}.{k}") for k, v in data.items()})
