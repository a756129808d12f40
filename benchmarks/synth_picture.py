"""Make docs/img/synth_example.png: one synthetic 640x480 image (``hccepose synth`` with the built-in
objects) beside the front and back coordinate label maps of one of its instances (object coordinates
normalised to [0, 1] with the models_info box and shown as RGB), rendered by ``render_labels`` for the
instance's 1.5x square crop (the box drawn on the image).

    python benchmarks/synth_picture.py [--out docs/img/synth_example.png] [--seed 4]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np

from hccepose.bop import BopDataset
from hccepose.bop.models_dir import load_models_dir
from hccepose.core.codec import normalise
from hccepose.core.geometry import square_crop
from hccepose.render import render_labels
from hccepose.synth import SynthConfig, generate_split

PANEL = 480


def _title(img: np.ndarray, text: str) -> None:
    cv2.putText(img, text, (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)


def make_picture(out: Path, seed: int, obj_id: int = 1, min_visib: float = 0.6) -> Path:
    """The first seed from ``seed`` on whose image shows object ``obj_id`` with visib_fract >= min_visib."""
    with tempfile.TemporaryDirectory() as tmp:
        for s in range(seed, seed + 50):
            ds_root = Path(tmp) / f"ds{s}"
            generate_split(SynthConfig(out=ds_root, objects=("drill", "block", "cup", "can"), scenes=1,
                                       images_per_scene=1, seed=s, targets_per_scene=(4, 5), distractors=3,
                                       progress=False))
            scene = BopDataset(ds_root).split("train_pbr").scene(0)
            cands = [(info.px_count_visib, k) for k, (g, info) in enumerate(zip(scene.gt(0), scene.gt_info(0)))
                     if g.obj_id == obj_id and info.visib_fract >= min_visib]
            if cands:
                break
        else:
            raise RuntimeError(f"seeds {seed}..{seed + 49}: no well visible instance of object {obj_id}")
        rgb = scene.read_rgb(0)
        K = scene.camera(0).K
        gt_id = max(cands)[1]
        gt, info = scene.gt(0)[gt_id], scene.gt_info(0)[gt_id]
        meshes, infos = load_models_dir(ds_root / "models")
        print(f"seed {s}, instance {gt_id}: visib_fract {info.visib_fract:.2f}")
    crop = square_crop(info.bbox_obj, 1.5)
    labels = render_labels(meshes[obj_id], infos[obj_id], K, gt.R, gt.t, crop, 256)
    panels = []
    for name, xyz in (("front xyz", labels.front_xyz), ("back xyz", labels.back_xyz)):
        c = np.clip(normalise(xyz.astype(np.float64), infos[obj_id]), 0.0, 1.0)
        img = np.where(labels.mask[..., None], np.rint(c * 255), 0).astype(np.uint8)
        img = cv2.resize(img, (PANEL, PANEL), interpolation=cv2.INTER_NEAREST)
        _title(img, f"{name} (obj {obj_id}, gt {gt_id})")
        panels.append(img)
    left = rgb.copy()
    half = crop.side / 2
    cv2.rectangle(left, (int(round(crop.cx - half)), int(round(crop.cy - half))),
                  (int(round(crop.cx + half)), int(round(crop.cy + half))), (255, 255, 0), 2)
    _title(left, "synthetic train_pbr image")
    left = cv2.resize(left, (PANEL * rgb.shape[1] // rgb.shape[0], PANEL), interpolation=cv2.INTER_AREA)
    sheet = np.hstack([left] + panels)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="docs/img/synth_example.png")
    ap.add_argument("--seed", type=int, default=4)
    args = ap.parse_args()
    path = make_picture(Path(args.out), args.seed)
    print(f"{path}: {path.stat().st_size / 1024:.0f} KB")


if __name__ == "__main__":
    main()
