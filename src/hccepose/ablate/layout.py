"""An ablation's folder on disk: where each training run and each prediction lives, the names of its files and
the keys (settings) that tell whether a step done earlier can be reused. The runner writes this layout and the
summary reads it; both import it from here."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Protocol

from hccepose.ablate.arms import INFERENCES

#: the command name in the marker of the folders an ablation makes (core.io.OWNED_MARKER)
MADE_BY = "hccepose ablate"
#: the settings of the run, with the steps per network fixed once
PLAN_FILE = "plan.json"
#: in a network's folder: the key it was started with
STARTED_FILE = "ablate_key.json"
#: in a network's or a prediction's folder: the key it finished with
DONE_FILE = "ablate_done.json"


class Seeds(Protocol):
    """What :func:`seed_list` reads of an ablation's settings (``AblationConfig``)."""

    first_seed: int
    seeds: int


def network_dir(out: str | Path, net: str, seed: int) -> Path:
    """The training run of network ``net`` with ``seed``: ``OUT/networks/NET/seedK``."""
    return Path(out) / "networks" / net / f"seed{seed}"


def prediction_dir(out: str | Path, net: str, variant: str, seed: int) -> Path:
    """The prediction and scores of one inference variant on one trained network: ``OUT/predictions/NET/VARIANT/
    seedK``."""
    return Path(out) / "predictions" / net / variant / f"seed{seed}"


def seed_list(cfg: Seeds) -> list[int]:
    """The training seeds, in order: ``first_seed`` .. ``first_seed + seeds - 1``."""
    return list(range(cfg.first_seed, cfg.first_seed + cfg.seeds))


def read_json(path: Path) -> Any:
    """The JSON content of ``path``; None when it is missing or unreadable (a step to redo)."""
    try:
        return json.loads(path.read_text()) if path.is_file() else None
    except (OSError, ValueError):
        return None


def canonical(value: Any) -> Any:
    """A JSON round trip (tuples become lists), so a key compares equal to the one read back from disk."""
    return json.loads(json.dumps(value, sort_keys=True, default=str))


def train_key(tcfg) -> dict:  # noqa: ANN001
    """What makes a trained network: its settings without where it is written, the device and the progress bar."""
    data = tcfg.to_dict()
    for name in ("out", "device", "progress"):
        data["run"].pop(name, None)
    return canonical(data)


def prediction_key(tkey: dict, variant: str, split: str, detections: str | None, vsd: bool) -> dict:
    """What makes one variant's scores: the network's key, the inference settings, the scored split, the boxes
    (a detection file or the GT) and whether AR includes VSD."""
    return canonical({"train": tkey, "inference": INFERENCES[variant].settings(), "split": split,
                      "boxes": str(Path(detections).resolve()) if detections else "gt", "vsd": vsd})
