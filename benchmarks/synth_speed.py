"""Synthetic data speed at 640x480: images per second per core for ``hccepose synth`` with the built-in
objects, and where the time goes (geometry/annotation vs shaded RGB vs file writing), with a bare
``render_rgb`` of the same scene as the baseline. Prints one JSON object.

    python benchmarks/synth_speed.py [--images 12] [--width 640 --height 480] [--workers 1]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from hccepose.synth import SynthConfig, generate_split, scene_writer
from hccepose.synth import generate as gen
from hccepose.synth.objects import BUILTIN_OBJECTS


def _profile(cfg: SynthConfig, repeats: int) -> dict:
    """Median seconds of the stages of one image, on the first scene's layout."""
    meshes, infos, ids = gen.load_objects(cfg)
    from dataclasses import replace

    from hccepose.render import render_rgb
    from hccepose.synth.scene import sample_layout
    from hccepose.synth.textures import TextureSource

    K = gen.camera_matrix(cfg)
    layout_params = replace(cfg.layout, targets_per_scene=cfg.targets_per_scene, distractors=cfg.distractors)
    ctx = scene_writer.SceneContext(cfg, meshes, infos, ids, K, TextureSource(), Path(cfg.out), layout_params)
    rng = np.random.default_rng(0)
    layout = sample_layout(rng, meshes, {i: infos[i].diameter for i in ids}, ids, layout_params, ctx.textures)
    found = None
    while found is None:
        found = scene_writer.try_camera(ctx, rng, layout)
    _, targets, occluders, _ = found
    posed = targets + occluders
    stages: dict[str, list[float]] = {"camera_and_annotation": [], "render_rgb": [], "background": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        while scene_writer.try_camera(ctx, rng, layout) is None:
            pass
        t1 = time.perf_counter()
        bg = ctx.textures.sample(rng, cfg.height, cfg.width)
        t2 = time.perf_counter()
        render_rgb([m for m, _, _ in posed], [(R, t) for _, R, t in posed], K, cfg.width, cfg.height,
                   background=bg, supersample=cfg.supersample, rng=rng)
        t3 = time.perf_counter()
        stages["camera_and_annotation"].append(t1 - t0)
        stages["background"].append(t2 - t1)
        stages["render_rgb"].append(t3 - t2)
    return {f"{k}_ms": round(1000 * float(np.median(v)), 1) for k, v in stages.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--images", type=int, default=12)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    objects = tuple(sorted(BUILTIN_OBJECTS))
    with tempfile.TemporaryDirectory() as tmp:
        common = dict(objects=objects, width=args.width, height=args.height, progress=False, seed=1)
        # warm-up (numba compiles once and caches)
        generate_split(SynthConfig(out=Path(tmp) / "warm", scenes=1, images_per_scene=1, **common))
        per_scene = max(1, args.images // max(args.workers, 1))
        cfg = SynthConfig(out=Path(tmp) / "ds", scenes=max(args.workers, 1), images_per_scene=per_scene,
                          workers=args.workers, **common)
        s = generate_split(cfg)
        stages = _profile(SynthConfig(out=Path(tmp) / "p", **common), repeats=5)
    out = {
        "benchmark": "synth_speed", "width": args.width, "height": args.height, "objects": list(objects),
        "images": s.images, "workers": args.workers, "cpu_count": os.cpu_count(), "seconds": s.seconds,
        "images_per_second": s.images_per_second,
        "images_per_second_per_worker": round(s.images_per_second / max(args.workers, 1), 3),
        "camera_tries_per_image": round(s.camera_tries / max(s.images, 1), 2),
        "stages_per_image": stages,
        "note": "per image: geometry renders of every object (full silhouettes), shaded RGB at 2x supersampling, "
                "jpg + 16-bit depth + 2 masks per instance written; stages measured on one layout",
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
