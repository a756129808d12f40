"""What one prediction run takes (:class:`PredictConfig`): the split and its boxes, the networks, the outputs,
the runtime, and the Estimator's settings as a section. Every leaf is a setting with its limits, so the command
line (``hccepose predict``) is generated from it and a library call is checked the same way."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any

from hccepose.bop.results import results_filename
from hccepose.config import ConfigError, from_dict, setting, validate
from hccepose.core.io import check_plain_name
from hccepose.core.threads import parse_threads
from hccepose.inference.runtime import RUNTIMES
from hccepose.inference.settings import InferenceSettings, is_setting

#: the fields that name files or folders (given as paths, kept as strings)
PATH_FIELDS = ("dataset", "out", "detections", "detector", "targets")


@dataclass(frozen=True)
class PredictConfig:
    """One prediction over a BOP split (or, with the image mode's inputs, one image). Boxes come from exactly
    one of ``detections``, ``gt_boxes`` and ``detector`` (or a given Estimator's detector)."""

    checkpoints: tuple[str, ...] = setting((), help="checkpoint files, run directories, or the output folder of "
                                                    "a training of several objects (every object run in it)")
    out: str | None = setting(None, help="output folder")
    dataset: str | None = setting(None, help="BOP dataset folder (split mode)")
    split: str = setting("test", help="split folder")
    detections: str | None = setting(None, help="BOP/COCO detection JSON with the 2D boxes")
    gt_boxes: bool = setting(False, help="use GT boxes (bbox_visib): the oracle")
    detector: str | None = setting(None, help="run this detector (run folder, detector.pt, or its 'hccepose "
                                              "export' .onnx) on each image, then the pose networks")
    min_score: float | None = setting(None, help="drop detector / detection-file boxes scored below this "
                                                 "(default: the detector's 0.05, a file's 0)", min=0, max=1)
    top_k: int | None = setting(None, help="at most K boxes per object and image, best first (then the BOP19 "
                                           "inst_count selection of the targets file)", min=1)
    targets: str | None = setting(None, help="test_targets_bop19.json: the images, and per image and object the "
                                             "inst_count best-scored boxes (BOP19); default: the dataset's")
    method: str = setting("hccepose", help="method name in the CSV file name (no '_')")
    depth: bool = setting(False, help="RGB-D: use each image's depth/ file (times its depth_scale): 3D-3D RANSAC, "
                                      "fusion with the RGB pose, ICP with the dataset's models/; the method gets "
                                      "'-rgbd' (split mode)")
    device: str = setting("cpu", help="cpu or cuda")
    runtime: str = setting("torch", help="what runs the pose networks: torch, or onnxruntime (checkpoints are "
                                         "exported in memory; .onnx files from 'hccepose export' need it)",
                           choices=RUNTIMES)
    pnp_threads: int = setting(1, help="PnP of this many instances of an image at once (threads)", min=1)
    inference: InferenceSettings = setting(default_factory=InferenceSettings,
                                           help="the Estimator's settings (when it is built here)")
    drop_low_confidence: bool = setting(False, help="leave poses below min_confidence out of the results CSV (by "
                                                    "default they are written with their low score; "
                                                    "estimates.jsonl flags them either way)")
    coords: bool = setting(True, help="save the coordinate maps (OUT/coords/*.npz: what eval's coordinate "
                                      "scores and the report's code maps read)")
    max_images: int | None = setting(None, help="process at most this many images (default all)", min=1)
    threads: str = setting("auto", help="CPU threads: auto (the faster of torch's count and one, measured from "
                                        "image to image) or a fixed count")
    progress: bool = setting(True, help="show a progress bar", flag=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "checkpoints", tuple(os.fspath(c) for c in self.checkpoints))
        for name in PATH_FIELDS:
            value = getattr(self, name)
            if isinstance(value, os.PathLike):
                object.__setattr__(self, name, os.fspath(value))
        validate(self)
        if sum((self.detections is not None, self.gt_boxes, self.detector is not None)) > 1:
            raise ConfigError("give one box source: detections, gt_boxes or detector (not allowed with each "
                              "other)", field="detector" if self.detector is not None else "detections")
        if self.gt_boxes and (self.min_score is not None or self.top_k is not None):
            raise ConfigError("the GT-box oracle takes no min_score / top_k (they filter detector or "
                              "detection-file boxes)", field="gt_boxes")
        _check_name(self.split, "split")
        _check_name(self.method, "method")
        try:
            results_filename(self.method, "dataset", "test")
        except ValueError:
            raise ConfigError(f"{self.method!r} must contain no '_' (BOP splits the results file name at '_'; "
                              f"use '-')", field="method") from None
        try:
            parse_threads(self.threads)
        except ValueError:
            raise ConfigError(f"must be 'auto' or a positive integer, got {self.threads!r}", field="threads") from None

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "predict settings") -> PredictConfig:
        """From a mapping of leaf names (the inference settings' too, flat) or with an ``inference`` section;
        ConfigError naming an unknown key or a bad value."""
        data = dict(data)
        section = data.pop("inference", None) or {}
        flat = {k: data.pop(k) for k in list(data) if is_setting(k)}
        cfg = from_dict(cls, data, source)
        if section or flat:
            cfg = dataclasses.replace(cfg, inference=InferenceSettings.from_dict({**section, **flat}, source))
        return cfg

    def results_method(self) -> str:
        """The method of the results file name: ``method``, with ``-rgbd`` for a depth run (BOP's RGB-D track is
        told by the method name)."""
        return f"{self.method}-rgbd" if self.depth and "rgbd" not in self.method.lower() else self.method


def _check_name(value: str, name: str) -> None:
    try:
        check_plain_name(value, name)
    except ValueError:
        raise ConfigError(f"{value!r} must be a plain name (no '/', '..', absolute path or spaces around it)",
                          field=name) from None
