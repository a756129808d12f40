"""``hccepose track``: poses for every frame of a video, a folder of frames or a camera, tracked.

Every flag is generated from :class:`hccepose.inference.track_run.TrackConfig` (its sections' too: the Estimator's
``--strategy``, ``--iterations``, ..., the Tracker's ``--smooth``, ``--lost-after``, ...). Writes OUT/ the BOP
results CSV (im_id = frame index), tracks.jsonl, overlay.mp4 and report.html."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging

from hccepose.bop.models_dir import load_models_dir
from hccepose.cli import flags
from hccepose.core.errors import MissingPathError
from hccepose.inference.track_run import TrackConfig, build_tracker, open_source, run_track, source_fps


def add_arguments(parser: argparse.ArgumentParser) -> None:
    flags.add_arguments(parser, TrackConfig)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = TrackConfig.from_dict(flags.values_from_args(args, TrackConfig), source="")
    open_source(cfg)  # a source that cannot be opened is reported before the networks load
    meshes = None
    if cfg.models is not None:
        from pathlib import Path

        if not Path(cfg.models).is_dir():
            raise MissingPathError(f"not a folder: {cfg.models}", field="models")
        meshes, _ = load_models_dir(cfg.models)
    tracker = build_tracker(cfg)
    video = on_frame = None
    if cfg.overlay:
        from hccepose.report.track_video import OverlayVideo, draw_track_overlay

        video = OverlayVideo(f"{cfg.out}/overlay.mp4", source_fps(cfg))
        infos = {o: n.info for o, n in tracker.estimator.networks.items()}

        def on_frame(frame, estimates, tr):
            video.write(draw_track_overlay(frame.image, tr.K, estimates, infos, meshes))

    try:
        summary = run_track(cfg, on_frame, tracker)
    finally:
        if video is not None:
            video.close()
    if cfg.overlay:
        from hccepose.report.track_video import write_track_page

        write_track_page(cfg.out, summary.tracks_jsonl, dataclasses.asdict(summary), "overlay.mp4")
    print(json.dumps(dataclasses.asdict(summary)))
    return 0
