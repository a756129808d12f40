"""ONNX export of the 2D detector's network, and a :class:`~hccepose.detect.predictor.Detector` that runs it with
onnxruntime (``hccepose export --detector RUN``; ``predict --detector FILE.onnx``).

The graph is the network alone: ImageNet-normalised images ``images`` [B, 3, H, W] (B, H, W dynamic; H, W
multiples of 2^(stages + 1)) -> ``heat_logits`` [B, K, H/4, W/4] and ``box_dist`` [B, 4, H/4, W/4]. The resize,
padding and peak decoding stay the Detector's, so an exported detector gives the torch detector's boxes.
Metadata (key ``hccepose``, JSON): ``format`` (:data:`DETECTOR_FORMAT`), ``version``, ``kind`` ("detector"),
``config`` (the DetectorConfig), ``step``, ``source``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hccepose.core.io import atomic_write_bytes
from hccepose.core.onnxrt import open_session
from hccepose.detect.checkpoint import checkpoint_path, load_detector_checkpoint
from hccepose.detect.network import DetectorConfig, build_detector
from hccepose.detect.predictor import Detector
from hccepose.model.export import METADATA_KEY, onnx_bytes, quantize_static_onnx

DETECTOR_FORMAT = "hccepose-onnx-detector"
DETECTOR_EXPORT_VERSION = 1


def export_detector(path: str | Path, out: str | Path | None = None) -> bytes:
    """A detector run folder's (or detector.pt's) network as ONNX bytes, also written atomically to ``out``."""
    ckpt = load_detector_checkpoint(path)
    cfg: DetectorConfig = ckpt["config"]
    net = build_detector(cfg)
    net.load_state_dict(ckpt["model"])
    mult = 2 ** (cfg.stages + 1)
    example = torch.randn(1, 3, 3 * mult, 4 * mult, generator=torch.Generator().manual_seed(0))
    axes = {0: "batch", 2: "height", 3: "width"}
    meta = {"format": DETECTOR_FORMAT, "version": DETECTOR_EXPORT_VERSION, "kind": "detector",
            "config": cfg.to_dict(), "step": int(ckpt["step"]), "source": str(checkpoint_path(path))}
    data = onnx_bytes(net, example, "images", ["heat_logits", "box_dist"],
                      {"images": axes, "heat_logits": axes, "box_dist": axes}, meta)
    if out is not None:
        atomic_write_bytes(out, data)
    return data


def quantize_detector_static(model_bytes: bytes, images: Sequence[np.ndarray], out: str | Path | None = None
                             ) -> bytes:
    """Static int8 (:func:`hccepose.model.export.quantize_static_onnx`) of an exported detector, calibrated on
    whole uint8 RGB images (of a training or validation split, never the scored one), resized and padded as
    :meth:`Detector.detect` does. ValueError when no image is given."""
    if not images:
        raise ValueError("quantize_detector_static needs at least one calibration image")
    detector = load_onnx_detector(model_bytes)
    batches = [detector._input(np.asarray(image))[0].numpy() for image in images]  # detect()'s input
    return quantize_static_onnx(model_bytes, batches, out)


class OnnxDetectorNet:
    """An exported detector network called as the torch one: x [B, 3, H, W] float -> (heatmap logits, box
    distances) as CPU torch tensors. ``config``: the DetectorConfig of its metadata."""

    def __init__(self, model: str | Path | bytes, threads: int | None = None, device: str = "cpu",
                 name: str | None = None) -> None:
        self.name = name or (str(model) if isinstance(model, (str, Path)) else "ONNX detector (bytes)")
        self.session = open_session(model, self.name, threads, device)
        meta = self.session.get_modelmeta().custom_metadata_map
        try:
            record = json.loads(meta[METADATA_KEY])
            if record.get("format") != DETECTOR_FORMAT or record.get("version") != DETECTOR_EXPORT_VERSION:
                raise ValueError(f"format {record.get('format')!r} version {record.get('version')!r}")
            self.config = DetectorConfig.from_dict(record["config"])
        except (KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
            raise ValueError(f"{self.name}: not an hccepose detector export ({exc}; make one from a detector run "
                             f"with the export command)") from exc
        self.metadata: dict[str, Any] = record

    def to(self, *args: Any, **kwargs: Any) -> OnnxDetectorNet:
        return self  # onnxruntime places it (Detector calls .to(device).eval() on its network)

    def eval(self) -> OnnxDetectorNet:
        return self

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        images = np.ascontiguousarray(x.detach().to("cpu", memory_format=torch.contiguous_format).numpy())
        heat, dist = self.session.run(None, {"images": images})
        return torch.from_numpy(heat), torch.from_numpy(dist)


def load_onnx_detector(model: str | Path | bytes, threads: int | None = None, device: str = "cpu",
                       **kwargs: Any) -> Detector:
    """A :class:`Detector` (``min_score``, ``top_k``, ... in ``kwargs``) running an exported detector (file or
    bytes)."""
    net = OnnxDetectorNet(model, threads=threads, device=device)
    kwargs.setdefault("name", f"detector:{Path(model).name}" if isinstance(model, (str, Path)) else "detector:onnx")
    return Detector(net, net.config, "cpu", **kwargs)  # type: ignore[arg-type]


def load_detector(path: str | Path, device: str = "cpu", **kwargs: Any) -> Detector:
    """A detector from a run folder / detector.pt (torch) or an exported ``.onnx`` file (onnxruntime)."""
    if Path(path).suffix == ".onnx":
        return load_onnx_detector(path, device=device, **kwargs)
    return Detector.from_checkpoint(path, device=device, **kwargs)
