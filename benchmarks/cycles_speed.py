"""Cycles' seconds per 640x480 image on the CPU at a few sample counts (with and without OpenImageDenoise), and
the image quality against a high-sample reference of the same scene (PSNR, dB). The scene: two built-in
objects and a distractor on a floor with a back wall, one point light and a dim world. Prints one JSON object.

    python benchmarks/cycles_speed.py [--threads 2] [--samples 1 2 4 8 16] [--reference 128]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import trimesh

from hccepose.mesh import Mesh
from hccepose.synth.cycles import CyclesSettings, PointLight, PosedObject, render_cycles
from hccepose.synth.generate import default_camera
from hccepose.synth.objects import builtin_object
from hccepose.synth.scene import look_at


def _scene() -> list[PosedObject]:
    a, _ = builtin_object("drill")
    b, _ = builtin_object("cup")
    floor = trimesh.creation.box((1500.0, 1500.0, 2.0))
    grey = Mesh(floor.vertices, floor.faces, vertex_colors=np.full(floor.vertices.shape, 120, np.uint8))
    R_floor, t_floor = look_at(np.array([0.0, -600.0, 450.0]), np.zeros(3))  # a camera looking down at the floor
    return [PosedObject(a, R_floor, R_floor @ np.array([-60.0, 0.0, 80.0]) + t_floor, 1, roughness=0.4, specular=0.6),
            PosedObject(b, R_floor, R_floor @ np.array([90.0, 40.0, 50.0]) + t_floor, 2, roughness=0.2, specular=0.9),
            PosedObject(grey, R_floor, t_floor, 0, roughness=0.8)]


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--samples", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    ap.add_argument("--reference", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    W, H = 640, 480
    K = default_camera(W, H)
    objs = _scene()
    lights = [PointLight(np.array([300.0, -500.0, 100.0]), 150.0, (1.0, 0.9, 0.8))]

    def timed(samples: int, denoise: bool) -> tuple[float, np.ndarray]:
        best, img = float("inf"), None
        for r in range(args.repeats):
            t0 = time.perf_counter()
            img = render_cycles(objs, K, W, H, lights, CyclesSettings(samples, denoise, "cpu", args.threads, seed=r),
                                world=(0.1, 0.1, 0.12))
            best = min(best, time.perf_counter() - t0)
        return best, img.rgb

    ref_s, ref = timed(args.reference, True)
    rows = []
    for s in args.samples:
        for dn in (True, False):
            sec, rgb = timed(s, dn)
            rows.append({"samples": s, "denoise": dn, "s_per_image": round(sec, 3),
                         "psnr_db": round(_psnr(rgb, ref), 2)})
    print(json.dumps({"width": W, "height": H, "threads": args.threads, "reference_samples": args.reference,
                      "reference_s": round(ref_s, 2), "rows": rows,
                      "note": "best of repeats; the machine is shared, timings are noisy"}))


if __name__ == "__main__":
    main()
