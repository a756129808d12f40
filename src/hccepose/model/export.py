"""ONNX export of a trained pose network: one ``.onnx`` file that is enough to run it (``hccepose export``).

The exported graph takes what the Estimator crops, uint8 RGB crops ``images`` [B, S, S, 3] (B dynamic), and
applies the ImageNet normalisation (:func:`hccepose.core.images.normalise_images`), the network and the sigmoid
of :func:`hccepose.model.decode.output_probabilities`; its outputs are

- ``mask_prob`` [B, S/2, S/2]: the visible-mask probability;
- ``codes`` [B, 2, S/2, S/2, C]: the code probabilities of (front, back), channels ``[x1..xL, y1..yL, z1..zL]``.

Decoding them to coordinates is :func:`hccepose.model.decode.decode_codes` (numpy), as for the torch network.
What that needs is stored as ONNX metadata (``metadata_props``), key :data:`METADATA_KEY`, a JSON object:
``format`` (:data:`POSE_FORMAT`), ``version``, ``kind`` ("pose"), ``obj_id``, ``model_info`` (the
models_info.json entry), ``scheme``, ``levels``, ``decode_levels``, ``crop_scale``, ``input_size``,
``output_size``, ``network`` (the NetworkConfig fields), ``step`` and ``source`` (the checkpoint's path).

The exporter is torch's TorchScript-based one (``dynamo=False``): it needs ``onnx`` only; the outputs match
torch within float32 rounding (tests/test_export.py states the tolerance).
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from hccepose.core.images import normalise_images
from hccepose.core.io import atomic_write_bytes
from hccepose.core.model_info import ModelInfo
from hccepose.model.checkpoint import Checkpoint, build_model
from hccepose.model.network import NetworkConfig, split_output

METADATA_KEY = "hccepose"
POSE_FORMAT = "hccepose-onnx"
EXPORT_VERSION = 1
OPSET = 17


class PoseExport(nn.Module):
    """uint8 RGB crops [B, S, S, 3] -> (mask probability [B, h, w], code probabilities [B, 2, h, w, C])."""

    def __init__(self, network: nn.Module, channels_per_surface: int) -> None:
        super().__init__()
        self.network = network
        self.channels = channels_per_surface

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mask_logit, front, back = split_output(self.network(normalise_images(images.permute(0, 3, 1, 2))),
                                               self.channels)
        codes = torch.sigmoid(torch.stack([front, back], 1)).permute(0, 1, 3, 4, 2)
        return torch.sigmoid(mask_logit[:, 0]), codes


def pose_record(obj_id: int, info: ModelInfo, scheme: str, levels: int, decode_levels: int | None,
                crop_scale: float, input_size: int, output_size: int, network: NetworkConfig | None = None,
                step: int = 0, source: str = "") -> dict[str, Any]:
    """The metadata record of an exported pose network (see the module docstring)."""
    net = None if network is None else {k: list(v) if isinstance(v, tuple) else v
                                        for k, v in dataclasses.asdict(network).items() if k != "pretrained"}
    return {"format": POSE_FORMAT, "version": EXPORT_VERSION, "kind": "pose", "obj_id": int(obj_id),
            "model_info": info.to_dict(), "scheme": scheme, "levels": int(levels),
            "decode_levels": None if decode_levels is None else int(decode_levels), "crop_scale": float(crop_scale),
            "input_size": int(input_size), "output_size": int(output_size), "network": net, "step": int(step),
            "source": str(source)}


def pose_metadata(ckpt: Checkpoint) -> dict[str, Any]:
    """:func:`pose_record` of a checkpoint."""
    return pose_record(ckpt.obj_id, ckpt.info, ckpt.scheme, ckpt.levels, ckpt.decode_levels, ckpt.crop_scale,
                       ckpt.input_size, ckpt.output_size, ckpt.network, ckpt.step, ckpt.source)


def onnx_bytes(module: nn.Module, example: torch.Tensor, input_name: str, output_names: list[str],
               dynamic_axes: dict[str, dict[int, str]], metadata: dict[str, Any], opset: int = OPSET) -> bytes:
    """``module`` (eval mode, CPU) exported to a checked ONNX model with ``metadata`` under :data:`METADATA_KEY`."""
    import onnx

    module = module.eval().to("cpu")
    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # shape checks traced as constants: by design
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter is the one chosen (docstring)
        torch.onnx.export(module, (example,), buffer, input_names=[input_name], output_names=output_names,
                          dynamic_axes=dynamic_axes, opset_version=opset, dynamo=False)
    model = onnx.load_from_string(buffer.getvalue())
    set_metadata(model, metadata)
    onnx.checker.check_model(model)
    return model.SerializeToString()


def set_metadata(model: Any, metadata: dict[str, Any]) -> None:
    """Store ``metadata`` (JSON) under :data:`METADATA_KEY` in an ``onnx.ModelProto``, replacing an older entry."""
    for i in reversed(range(len(model.metadata_props))):
        if model.metadata_props[i].key == METADATA_KEY:
            del model.metadata_props[i]
    entry = model.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(metadata, sort_keys=True)


def pose_onnx_bytes(network: nn.Module, input_size: int, channels_per_surface: int, metadata: dict[str, Any],
                    batch: int = 2) -> bytes:
    """A pose network (logits [B, 1 + 2C, h, w] from normalised [B, 3, S, S]) as ONNX bytes of :class:`PoseExport`
    with a dynamic batch axis (``batch`` is only the tracing example's)."""
    s = int(input_size)
    example = torch.randint(0, 256, (batch, s, s, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    return onnx_bytes(PoseExport(network, channels_per_surface), example, "images", ["mask_prob", "codes"],
                      {"images": {0: "batch"}, "mask_prob": {0: "batch"}, "codes": {0: "batch"}}, metadata)


def export_pose_network(ckpt: Checkpoint, out: str | Path | None = None) -> bytes:
    """The checkpoint's network as ONNX bytes with its metadata, also written atomically to ``out`` when given."""
    data = pose_onnx_bytes(build_model(ckpt, "cpu"), ckpt.input_size, ckpt.network.code_channels,
                           pose_metadata(ckpt))
    if out is not None:
        atomic_write_bytes(out, data)
    return data


def quantize_static_onnx(model_bytes: bytes, batches: Sequence[np.ndarray], out: str | Path | None = None) -> bytes:
    """onnxruntime's static int8 quantisation of an exported model (a pose network's or the detector's):
    weights int8 per output channel, activations uint8 with the ranges (min / max) that the calibration inputs
    ``batches`` (each a value of the model's one input) reach, as QLinearConv / QLinearMatMul operators
    (onnxruntime's int8 kernels). The hccepose metadata is kept, with ``"quantization": "static-int8"``. Written
    atomically to ``out`` when given."""
    import tempfile

    import onnx
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    src = onnx.load_from_string(model_bytes)
    meta = {p.key: p.value for p in src.metadata_props}
    name = src.graph.input[0].name

    class _Inputs(CalibrationDataReader):
        def __init__(self) -> None:
            self.batches = iter(batches)

        def get_next(self) -> dict[str, np.ndarray] | None:
            value = next(self.batches, None)
            return None if value is None else {name: np.ascontiguousarray(value)}

    with tempfile.TemporaryDirectory(prefix="hccepose-int8-") as tmp:
        fp32, pre, int8 = Path(tmp) / "fp32.onnx", Path(tmp) / "pre.onnx", Path(tmp) / "int8.onnx"
        fp32.write_bytes(model_bytes)
        previous = logging.root.manager.disable
        logging.disable(logging.WARNING)  # the quantiser warns on the root logger about every integer shape tensor
        try:
            quant_pre_process(str(fp32), str(pre))  # shape inference and graph clean-up, as onnxruntime advises
            quantize_static(str(pre), str(int8), _Inputs(), quant_format=QuantFormat.QOperator,
                            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, per_channel=True)
        finally:
            logging.disable(previous)
        model = onnx.load(int8)
    if METADATA_KEY in meta:
        set_metadata(model, {**json.loads(meta[METADATA_KEY]), "quantization": "static-int8"})
    data = model.SerializeToString()
    if out is not None:
        atomic_write_bytes(out, data)
    return data


def quantize_int8_static(model_bytes: bytes, calibration: np.ndarray, out: str | Path | None = None,
                         batch: int = 16) -> bytes:
    """:func:`quantize_static_onnx` of an exported pose network, calibrated on ``calibration`` crops (uint8
    [N, S, S, 3], the Estimator's crops of a validation split: never the test split), ``batch`` at a time.
    ValueError when ``calibration`` is not uint8 crops of the network's input size."""
    import onnx

    meta = {p.key: p.value for p in onnx.load_from_string(model_bytes).metadata_props}
    s = json.loads(meta[METADATA_KEY]).get("input_size") if METADATA_KEY in meta else None
    calibration = np.asarray(calibration)
    if calibration.dtype != np.uint8 or calibration.ndim != 4 or calibration.shape[3] != 3 or len(calibration) == 0 \
            or (s is not None and calibration.shape[1:3] != (s, s)):
        raise ValueError(f"calibration must be uint8 crops [N >= 1, {s}, {s}, 3], got {calibration.dtype} "
                         f"{calibration.shape}")
    batches = np.array_split(calibration, max(1, -(-len(calibration) // batch)))
    return quantize_static_onnx(model_bytes, batches, out)


def quantize_int8(model_bytes: bytes, out: str | Path | None = None) -> bytes:
    """onnxruntime's dynamic int8 quantisation (weights int8, activations quantised at run time) of an exported
    model; the metadata is kept. Written atomically to ``out`` when given."""
    import tempfile

    import onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic

    src = onnx.load_from_string(model_bytes)
    meta = {p.key: p.value for p in src.metadata_props}
    with tempfile.TemporaryDirectory(prefix="hccepose-int8-") as tmp:
        fp32, int8 = Path(tmp) / "fp32.onnx", Path(tmp) / "int8.onnx"
        fp32.write_bytes(model_bytes)
        quantize_dynamic(fp32, int8, weight_type=QuantType.QInt8)
        model = onnx.load(int8)
    if METADATA_KEY in meta:
        record = json.loads(meta[METADATA_KEY])
        set_metadata(model, {**record, "quantization": "dynamic-int8"})
    data = model.SerializeToString()
    if out is not None:
        atomic_write_bytes(out, data)
    return data
