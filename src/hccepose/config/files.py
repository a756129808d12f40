"""Config files: YAML, TOML or JSON, chosen by the suffix; written atomically."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml

from hccepose.config.schema import ConfigError, from_dict, to_dict

try:  # Python >= 3.11
    import tomllib
except ImportError:  # pragma: no cover - Python 3.10 without tomli
    try:
        import tomli as tomllib
    except ImportError:
        tomllib = None


def _toml_value(v: Any, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x, where) for x in v) + "]"
    raise ConfigError(f"cannot write {where}={v!r} to TOML")


def _dump_toml(data: dict[str, Any], prefix: str = "") -> str:
    """TOML for a mapping of values and (nested) tables (None values are left out: TOML has no null)."""
    lines, tables = [], []
    for k, v in data.items():
        if v is None:
            continue
        if isinstance(v, dict):
            tables.append((f"{prefix}{k}", v))
        else:
            lines.append(f"{k} = {_toml_value(v, prefix + k)}")
    text = "\n".join(lines) + ("\n" if lines else "")
    for name, table in tables:
        text += f"\n[{name}]\n" + _dump_toml(table, f"{name}.")
    return text


def read_mapping(path: str | Path) -> dict[str, Any]:
    """The mapping in a .yaml/.yml/.toml/.json file (ConfigError naming the file when it cannot be read)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in (".yaml", ".yml", ".toml", ".json"):
        raise ConfigError(f"config file {path}: unknown format {suffix!r} (use .yaml, .toml or .json)")
    if suffix == ".toml" and tomllib is None:
        raise ConfigError(f"config file {path}: reading TOML needs Python >= 3.11 or the tomli package")
    text = path.read_text()
    try:
        if suffix == ".toml":
            data = tomllib.loads(text)
        elif suffix == ".json":
            data = json.loads(text)
        else:
            data = yaml.safe_load(text) or {}
    except (yaml.YAMLError, ValueError) as e:  # TOMLDecodeError and JSONDecodeError are ValueErrors
        raise ConfigError(f"config file {path} is malformed: {e}") from e
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def load_config(path: str | Path, cls: type) -> Any:
    """Load a config of settings class ``cls`` from YAML, TOML or JSON (chosen by the suffix)."""
    return from_dict(cls, read_mapping(path), source=str(path))


def dump_config(cfg: Any, suffix: str) -> str:
    """The text of a config file in the format of ``suffix`` (.yaml, .toml or .json)."""
    data = to_dict(cfg)
    suffix = suffix.lower()
    if suffix in (".yaml", ".yml"):
        return yaml.safe_dump(data, sort_keys=False)
    if suffix == ".toml":
        return _dump_toml(data)
    if suffix == ".json":
        return json.dumps(data, indent=2) + "\n"
    raise ConfigError(f"config file: unknown format {suffix!r} (use .yaml, .toml or .json)")


def save_config(cfg: Any, path: str | Path) -> Path:
    """Write a config as YAML, TOML or JSON (chosen by the suffix), atomically; returns the path."""
    from hccepose.core.io import atomic_write_text

    path = Path(path)
    return atomic_write_text(path, dump_config(cfg, path.suffix))
