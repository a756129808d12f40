"""The mechanism of the settings records: fields with help text and limits (:func:`setting`), one validator
(:func:`validate`), one (de)serialiser that also reads the flat format of older files and checkpoints
(:func:`from_dict`, :func:`to_dict`, :func:`nest`, :func:`merge`), and config files (YAML, TOML or JSON).

The records themselves live beside the code that reads them (:mod:`hccepose.train.config`'s TrainConfig, say);
``hccepose.cli.flags`` turns every leaf of a record into a command-line flag. An unknown key or a value of the
wrong type raises :class:`ConfigError` naming the source and the key. This package does not import torch.
"""

from hccepose.config.files import dump_config, load_config, read_mapping, save_config
from hccepose.config.schema import (
    ConfigError,
    check_fields,
    from_dict,
    leaves,
    merge,
    nest,
    setting,
    to_dict,
    validate,
)

__all__ = [
    "ConfigError", "check_fields", "dump_config", "from_dict", "leaves", "load_config", "merge", "nest", "read_mapping",
    "save_config", "setting", "to_dict", "validate",
]
