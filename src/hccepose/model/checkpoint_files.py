"""The file names of a training run's checkpoints, in a module without torch (predict's modules find a run
folder's checkpoint without loading the networks): training writes :data:`LAST_CHECKPOINT` every
``checkpoint_interval`` steps and at the end, and :data:`BEST_CHECKPOINT` on each new best validation key;
readers of a run folder take the best one when it exists (:func:`find_checkpoint`)."""

from __future__ import annotations

from pathlib import Path

#: the checkpoint of the best validation key so far (written only with a validation split)
BEST_CHECKPOINT = "best.pt"
#: the latest checkpoint (the one a resumed run continues from)
LAST_CHECKPOINT = "last.pt"
#: a run folder's checkpoints in the order a reader prefers them
CHECKPOINT_NAMES = (BEST_CHECKPOINT, LAST_CHECKPOINT)


def find_checkpoint(run_dir: str | Path) -> Path | None:
    """``RUN_DIR/best.pt`` when it is a file, else ``RUN_DIR/last.pt`` when it is, else None."""
    for name in CHECKPOINT_NAMES:
        path = Path(run_dir) / name
        if path.is_file():
            return path
    return None


__all__ = ["BEST_CHECKPOINT", "CHECKPOINT_NAMES", "LAST_CHECKPOINT", "find_checkpoint"]
