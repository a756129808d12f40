"""The onnxruntime path of the Estimator: an exported pose network (:mod:`hccepose.model.export`) run by
onnxruntime, with the metadata that decoding its output needs. This module imports no torch.

:class:`OnnxPoseNetwork` is called like the torch path's network + sigmoid: uint8 RGB crops [B, S, S, 3] ->
(mask probability [B, h, w], code probabilities [B, 2, h, w, C]), float32 numpy.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from hccepose.core.model_info import ModelInfo
from hccepose.core.onnxrt import open_session
from hccepose.core.threads import usable_cores

#: the metadata key and format tag of hccepose's exported files (the same strings as hccepose.model.export,
#: repeated here so that this path needs no torch; tests/test_export.py checks they agree)
METADATA_KEY = "hccepose"
POSE_FORMAT = "hccepose-onnx"
READ_VERSIONS = (1,)
_REQUIRED = ("obj_id", "model_info", "scheme", "levels", "decode_levels", "crop_scale", "input_size", "output_size")
RUNTIMES = ("torch", "onnxruntime")


def torch_loaded() -> bool:
    """Whether this process has imported torch (a torch network, the torch detector or training runs in it)."""
    return "torch" in sys.modules


def default_threads() -> int:
    """onnxruntime's intra-op threads when none are asked for: torch's count when torch is loaded (``--threads``
    and ``OMP_NUM_THREADS`` set it), else ``OMP_NUM_THREADS`` or the cores this process may use."""
    if torch_loaded():
        return int(sys.modules["torch"].get_num_threads())
    env = os.environ.get("OMP_NUM_THREADS", "")
    return int(env) if env.isdigit() and int(env) > 0 else usable_cores()


def check_runtime(runtime: str) -> str:
    """``runtime`` when it is one of :data:`RUNTIMES`, else ValueError naming it."""
    if runtime not in RUNTIMES:
        raise ValueError(f"runtime must be one of {RUNTIMES}, got {runtime!r}")
    return runtime


def read_pose_metadata(meta: dict[str, str], name: str) -> dict[str, Any]:
    """The hccepose record of an ONNX file's ``custom_metadata_map``; ValueError naming the file when it has none,
    is another format or version, or lacks a field."""
    if METADATA_KEY not in meta:
        raise ValueError(f"{name}: not an hccepose ONNX export (no {METADATA_KEY!r} metadata; export a "
                         f"checkpoint with 'hccepose export')")
    try:
        record = json.loads(meta[METADATA_KEY])
    except json.JSONDecodeError as exc:
        raise ValueError(f"{name}: unreadable {METADATA_KEY!r} metadata ({exc})") from exc
    if not isinstance(record, dict) or record.get("format") != POSE_FORMAT:
        raise ValueError(f"{name}: metadata is not of format {POSE_FORMAT!r}")
    if record.get("version") not in READ_VERSIONS:
        raise ValueError(f"{name}: export version {record.get('version')!r}, this program reads {READ_VERSIONS}")
    if record.get("kind") != "pose":
        raise ValueError(f"{name}: an ONNX export of kind {record.get('kind')!r}, not a pose network")
    missing = [k for k in _REQUIRED if k not in record]
    if missing:
        raise ValueError(f"{name}: export metadata lacks {missing}")
    return record


class OnnxPoseNetwork:
    """An exported pose network in an onnxruntime session (``model``: a file or the ONNX bytes).

    ``metadata``: the export's record; ``info``: the object's ModelInfo; ``name``: the file (for messages)."""

    def __init__(self, model: str | Path | bytes, threads: int | None = None, device: str = "cpu",
                 name: str | None = None) -> None:
        self.name = name or (str(model) if isinstance(model, (str, Path)) else "ONNX model (bytes)")
        self.session = open_session(model, self.name, threads, device)
        self.metadata = read_pose_metadata(self.session.get_modelmeta().custom_metadata_map, self.name)
        try:
            self.info = ModelInfo.from_dict(self.metadata["model_info"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{self.name}: bad model_info in the export metadata ({exc})") from exc
        self.input_name = self.session.get_inputs()[0].name

    @property
    def quantized(self) -> bool:
        return self.metadata.get("quantization") is not None

    def __call__(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """uint8 crops [B, S, S, 3] -> (mask probability [B, h, w], code probabilities [B, 2, h, w, C])."""
        s = self.metadata["input_size"]
        if images.dtype != np.uint8 or images.ndim != 4 or images.shape[1:] != (s, s, 3):
            raise ValueError(f"{self.name}: input must be uint8 [B, {s}, {s}, 3], got {images.dtype} {images.shape}")
        mask_prob, codes = self.session.run(None, {self.input_name: np.ascontiguousarray(images)})
        return mask_prob, codes
