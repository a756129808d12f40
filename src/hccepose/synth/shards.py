"""Shards of one synthetic split, for datasets that outgrow one machine.

``synth --shard K/N`` writes the K-th (1-based) of N disjoint, contiguous scene ranges of the split into its own
dataset folder ``OUT/shard-K-of-N`` (models, camera.json, the split's scenes and, for test splits, their
targets), closed by :data:`SHARD_RECORD`. A scene's random stream depends only on the seed and the scene id
(synth.generate), so the shards of a split hold exactly the scenes one run would write.
:mod:`hccepose.synth.merge` joins the shard folders into one split (``hccepose synth-merge``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, fields
from pathlib import Path

from hccepose.core.errors import ConfigError
from hccepose.core.io import atomic_write_json

#: the file a finished shard writes last in its dataset folder: {"shard": [K, N], "scenes": [first, end), ...}
SHARD_RECORD = "shard.json"
#: settings that may differ between the shards of one split (where they run, not what they write);
#: the models and textures are compared by their files, not by their paths
_RUN_ONLY = ("out", "workers", "progress", "overwrite", "shard", "models_dir", "textures_dir", "device")
#: the name of a shard's dataset folder
_SHARD_FOLDER = re.compile(r"^shard-(\d+)-of-(\d+)$")


@dataclass(frozen=True)
class ShardSpec:
    """Shard ``index`` (1-based) of ``count``."""

    index: int
    count: int

    @property
    def folder_name(self) -> str:
        return f"shard-{self.index}-of-{self.count}"

    def scene_range(self, first_scene_id: int, scenes: int) -> tuple[int, int]:
        """The scene ids [first, end) of this shard: N contiguous ranges of near-equal size covering
        ``first_scene_id .. first_scene_id + scenes``."""
        lo = first_scene_id + (self.index - 1) * scenes // self.count
        hi = first_scene_id + self.index * scenes // self.count
        return lo, hi


def parse_shard(text: str | None, scenes: int, field: str = "shard") -> ShardSpec | None:
    """``"K/N"`` (1 <= K <= N <= scenes) as a ShardSpec; None for None. ConfigError naming ``field`` otherwise."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if m is None:
        raise ConfigError(f"{text!r} is not K/N (shard K of N, e.g. 1/4)", field=field)
    k, n = int(m.group(1)), int(m.group(2))
    if n < 1 or not 1 <= k <= n:
        raise ConfigError(f"{text!r}: needs 1 <= K <= N (shard K of N, counted from 1)", field=field)
    if n > scenes:
        raise ConfigError(f"{text!r}: {n} shards of {scenes} scene(s) would leave shards empty; use at most "
                          f"{scenes} shards or more scenes", field=field)
    return ShardSpec(k, n)


def _plain(value):
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def split_settings(cfg) -> dict:
    """The settings of a SynthConfig that decide the content of the whole split (the same for every shard)."""
    out = {}
    for f in fields(cfg):
        if f.name in _RUN_ONLY or not f.metadata.get("flag", True):
            continue
        value = _plain(getattr(cfg, f.name))
        if value is None or isinstance(value, (str, int, float, bool, list)):
            out[f.name] = value
    return out


def write_shard_record(dataset: Path, cfg, spec: ShardSpec, scene_range: tuple[int, int]) -> Path:
    """Close a finished shard's folder: :data:`SHARD_RECORD` with the shard, its scenes and the split's settings."""
    return atomic_write_json(dataset / SHARD_RECORD, {
        "complete": True, "shard": [spec.index, spec.count], "split": cfg.split, "scenes": list(scene_range),
        "settings": split_settings(cfg)})


def shard_folders(folder: str | Path) -> list[Path]:
    """The shard folders (``shard-K-of-N``) directly inside ``folder``, by K."""
    found = []
    for p in Path(folder).iterdir() if Path(folder).is_dir() else []:
        m = _SHARD_FOLDER.match(p.name)
        if m and p.is_dir():
            found.append((int(m.group(1)), p))
    return [p for _, p in sorted(found)]
