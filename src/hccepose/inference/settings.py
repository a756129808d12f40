"""The Estimator's settings (:class:`InferenceSettings`): the PnP's (:class:`hccepose.pnp.PnPSettings`) and the
RGB-D path's (:class:`hccepose.rgbd.RGBDSettings`) sections, and the mask threshold that decides which pixels
give correspondences.

Leaf names are unique across the sections, so the settings also load from, and are written as, one flat mapping
(the ``settings`` of run.json, an ablation's variant, the Estimator's keyword overrides ``strategy="f"``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from hccepose.config import ConfigError, from_dict, leaves, setting, to_dict, validate
from hccepose.pnp.settings import PnPSettings
from hccepose.rgbd.settings import RGBDSettings


@dataclass(frozen=True)
class InferenceSettings:
    """How the Estimator turns network outputs into poses."""

    pnp: PnPSettings = setting(default_factory=PnPSettings, help="the RANSAC-PnP of each crop")
    rgbd: RGBDSettings = setting(default_factory=RGBDSettings, help="the RGB-D path (with a depth image)")
    mask_threshold: float = setting(0.5, help="mask probability from which a pixel's correspondences are used",
                                    above=0, max=0.999999)

    def __post_init__(self) -> None:
        validate(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "inference settings") -> InferenceSettings:
        """From a sectioned or a flat mapping (leaf names); ConfigError naming an unknown key or a bad value."""
        return from_dict(cls, data, source)

    def to_flat(self) -> dict[str, Any]:
        """Every leaf setting by its name (JSON types), sections left out: what run.json records."""
        nested = to_dict(self)
        out = {}
        for path, _, _ in leaves(type(self)):
            value: Any = nested
            for part in path.split("."):
                value = value[part]
            out[path.split(".")[-1]] = value
        return out

    def with_changes(self, **changes: Any) -> InferenceSettings:
        """These settings with ``changes`` applied, each a leaf name (``strategy="f"``) or a whole section
        (``rgbd=RGBDSettings(...)``); checked, ConfigError naming an unknown name or a bad value."""
        sections: dict[str, dict[str, Any]] = {}
        top: dict[str, Any] = {}
        for key, value in changes.items():
            if key in _TOP:
                top[key] = value
            elif key in _SECTION_OF:
                sections.setdefault(_SECTION_OF[key], {})[key] = value
            else:
                raise ConfigError(f"unknown inference setting; known: {sorted(_TOP | set(_SECTION_OF))}", field=key)
        for name, leaf_changes in sections.items():
            top[name] = dataclasses.replace(top.get(name, getattr(self, name)), **leaf_changes)
        return dataclasses.replace(self, **top)


#: the fields of InferenceSettings, and the section of every leaf setting inside one
_TOP = frozenset(f.name for f in dataclasses.fields(InferenceSettings))
_SECTION_OF = {path.split(".")[-1]: path.split(".")[0] for path, _, _ in leaves(InferenceSettings) if "." in path}


def inference_settings(settings: InferenceSettings | None = None, **changes: Any) -> InferenceSettings:
    """``settings`` (default: the defaults) with ``changes`` (see :meth:`InferenceSettings.with_changes`)."""
    base = settings if settings is not None else InferenceSettings()
    if not isinstance(base, InferenceSettings):
        raise ConfigError(f"must be an InferenceSettings, got {type(base).__name__}", field="settings")
    return base.with_changes(**changes) if changes else base


def is_setting(name: str) -> bool:
    """True when ``name`` is an InferenceSettings leaf or section (an Estimator keyword that sets it)."""
    return name in _TOP or name in _SECTION_OF
