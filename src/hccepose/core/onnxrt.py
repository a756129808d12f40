"""onnxruntime sessions as this project opens them (the pose networks' and the detector's): options, providers.

Imports neither torch nor onnxruntime at module level (onnxruntime is the optional ``onnx`` extra).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hccepose.core.errors import RunError


def onnxruntime_module() -> Any:
    """The onnxruntime module; RuntimeError saying which extra to install when it is missing."""
    try:
        import onnxruntime
    except ImportError as exc:
        raise RunError("the onnxruntime runtime needs the 'onnx' extra: pip install 'hccepose[onnx]'") from exc
    return onnxruntime


def session_options(threads: int | None = None) -> Any:
    """onnxruntime session options: ``threads`` intra-op threads (None: onnxruntime's choice), one inter-op
    thread, every graph optimisation, and no spinning of idle threads (PnP threads run beside the network)."""
    ort = onnxruntime_module()
    opts = ort.SessionOptions()
    if threads is not None:
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.log_severity_level = 3
    return opts


def providers(device: str = "cpu") -> list[str]:
    """onnxruntime execution providers for ``device`` ("cpu", "cuda", "cuda:N"); RuntimeError when CUDA is asked
    for and this onnxruntime build has no CUDA provider."""
    ort = onnxruntime_module()
    if device.startswith("cuda"):
        if "CUDAExecutionProvider" not in ort.get_available_providers():
            raise RunError(f"device {device!r}: this onnxruntime has no CUDAExecutionProvider (install "
                               f"onnxruntime-gpu)")
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    return ["CPUExecutionProvider"]


def open_session(model: str | Path | bytes, name: str, threads: int | None = None, device: str = "cpu") -> Any:
    """An InferenceSession of an ONNX file or bytes; FileNotFoundError / ValueError naming ``name`` when the file
    is missing or onnxruntime cannot load it."""
    ort = onnxruntime_module()
    if isinstance(model, (str, Path)):
        if not Path(model).is_file():
            raise FileNotFoundError(f"ONNX model not found: {model}")
        model = str(model)
    opts, provs = session_options(threads), providers(device)
    try:
        return ort.InferenceSession(model, sess_options=opts, providers=provs)
    except Exception as exc:  # onnxruntime's Fail / InvalidProtobuf / InvalidGraph are no builtin types
        raise ValueError(f"{name}: onnxruntime cannot load it ({type(exc).__name__}: {exc})") from exc
