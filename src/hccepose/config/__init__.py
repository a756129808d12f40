"""Typed, serialisable settings: nested dataclasses with one validator, one (de)serialiser and CLI flags
generated from the fields.

:class:`TrainConfig` holds every setting of one training run in sections (``data``, ``network``, ``loss``,
``optim``, ``validation``, ``run``); :class:`InferenceSettings` those of the Estimator. Each leaf field carries
its constraints and help text in its metadata (:func:`setting`); :func:`validate` checks them all, and
``hccepose.cli.flags`` turns every leaf into a command-line flag, so a setting cannot exist without its
flag. Leaf names are unique across a config's sections, so a flat mapping
(the format of configs and checkpoints written before the sections existed) still loads: each key goes to the
section that has it. An unknown key or a value of the wrong type raises :class:`ConfigError` naming the source
and the key. This module does not import torch.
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
from hccepose.config.settings import (
    CODE_MASKS,
    LR_SCHEDULES,
    PRESETS,
    RECIPES,
    REFINE_ERRORS,
    SCHEMES,
    STRATEGIES,
    WEIGHTINGS,
    DataSettings,
    InferenceSettings,
    LossSettings,
    NetworkSettings,
    OptimSettings,
    RunSettings,
    TrainConfig,
    ValidationSettings,
    recipe,
)

__all__ = [
    "CODE_MASKS", "LR_SCHEDULES", "PRESETS", "RECIPES", "REFINE_ERRORS", "SCHEMES", "STRATEGIES", "WEIGHTINGS",
    "ConfigError", "DataSettings", "InferenceSettings", "LossSettings", "NetworkSettings", "OptimSettings",
    "RunSettings", "TrainConfig", "ValidationSettings", "check_fields", "dump_config",
    "from_dict", "leaves", "load_config", "merge", "nest", "read_mapping", "recipe", "save_config", "setting",
    "to_dict",
    "validate",
]
