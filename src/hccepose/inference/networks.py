"""The pose networks of an Estimator: :class:`ObjectNetwork` (one object's network with what decoding its
output needs) and loading them from checkpoints, run folders or exported ``.onnx`` files."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from hccepose.config import ConfigError
from hccepose.core import codec
from hccepose.core.model_info import ModelInfo
from hccepose.inference.runtime import OnnxPoseNetwork
from hccepose.model.checkpoint_files import BEST_CHECKPOINT, LAST_CHECKPOINT, find_checkpoint

if TYPE_CHECKING:
    import torch

    from hccepose.model.checkpoint import SharedCheckpoint


@dataclass
class ObjectNetwork:
    """A trained network for one object with what decoding its output needs. ``model``: a torch module (logits
    from normalised images) or an :class:`~hccepose.inference.runtime.OnnxPoseNetwork` (probabilities from uint8
    crops)."""

    obj_id: int
    model: torch.nn.Module | OnnxPoseNetwork
    info: ModelInfo
    scheme: str
    levels: int
    input_size: int
    output_size: int
    crop_scale: float = 1.5
    decode_levels: int | None = None  # decode from the first levels only (chosen at the end of training)
    head: int | None = None  # the object's index in a shared network (``model``: the one SharedCodeNetwork)

    @classmethod
    def from_onnx(cls, model: OnnxPoseNetwork) -> ObjectNetwork:
        """The network of an exported file, its settings read from the file's metadata."""
        m = model.metadata
        return cls(obj_id=int(m["obj_id"]), model=model, info=model.info, scheme=m["scheme"], levels=int(m["levels"]),
                   input_size=int(m["input_size"]), output_size=int(m["output_size"]),
                   crop_scale=float(m["crop_scale"]),
                   decode_levels=None if m["decode_levels"] is None else int(m["decode_levels"]))

    def to_onnx(self, threads: int | None = None, device: str = "cpu") -> ObjectNetwork:
        """This network (a torch module) exported in memory and run by onnxruntime."""
        from hccepose.model.export import pose_onnx_bytes, pose_record

        record = pose_record(self.obj_id, self.info, self.scheme, self.levels, self.decode_levels, self.crop_scale,
                             self.input_size, self.output_size, source=f"in-memory export of object {self.obj_id}")
        module = self.model
        if self.head is not None:  # one object of a shared network, exported on its own
            from hccepose.model.shared import ObjectView

            module = ObjectView(self.model, self.head)
        data = pose_onnx_bytes(module, self.input_size, codec.code_channels(self.scheme, self.levels), record)
        onnx_model = OnnxPoseNetwork(data, threads=threads, device=device, name=record["source"])
        return dataclasses.replace(self, model=onnx_model, head=None)


def load_networks(paths: Sequence[str | Path], runtime: str, device: str, threads: int | None
                  ) -> list[ObjectNetwork]:
    """The networks of checkpoint files, run folders (best.pt, else last.pt) and, with ``runtime="onnxruntime"``,
    exported ``.onnx`` files (``threads``: their sessions' intra-op threads). Torch modules are built on the CPU."""
    networks = []
    for path in paths:
        if Path(path).suffix == ".onnx":
            if runtime != "onnxruntime":
                raise ConfigError(f"{path}: an ONNX file runs with the runtime onnxruntime, not {runtime!r}",
                                  field="runtime")
            networks.append(ObjectNetwork.from_onnx(OnnxPoseNetwork(path, threads=threads, device=device)))
            continue
        from hccepose.model.checkpoint import SharedCheckpoint, build_model, load_any_checkpoint

        ckpt = load_any_checkpoint(resolve_checkpoint(path))
        if isinstance(ckpt, SharedCheckpoint):
            networks.extend(shared_networks(ckpt))
            continue
        networks.append(ObjectNetwork(
            obj_id=ckpt.obj_id, model=build_model(ckpt, "cpu"), info=ckpt.info, scheme=ckpt.scheme,
            levels=ckpt.levels, input_size=ckpt.input_size, output_size=ckpt.output_size,
            crop_scale=ckpt.crop_scale, decode_levels=ckpt.decode_levels,
        ))
    return networks


def shared_networks(ckpt: SharedCheckpoint) -> list[ObjectNetwork]:
    """One ObjectNetwork per object of a shared checkpoint, all holding the same network module (built once)."""
    from hccepose.model.checkpoint import build_shared_model

    model = build_shared_model(ckpt, "cpu")
    return [ObjectNetwork(obj_id=obj_id, model=model, info=ckpt.infos[obj_id], scheme=ckpt.scheme, levels=ckpt.levels,
                          input_size=ckpt.input_size, output_size=ckpt.output_size, crop_scale=ckpt.crop_scale,
                          decode_levels=ckpt.decode_levels.get(obj_id), head=k)
            for k, obj_id in enumerate(ckpt.obj_ids)]


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or a run directory's best.pt (else last.pt)."""
    path = Path(path)
    if path.is_dir():
        found = find_checkpoint(path)
        if found is None:
            raise FileNotFoundError(f"{path}: run directory has no {BEST_CHECKPOINT} or {LAST_CHECKPOINT}")
        return found
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    return path
