"""A new user's CPU training run on a busy machine: steps made by ``hccepose train --recipe cpu`` in a fixed time,
idle and beside competing CPU-bound processes, with the recipe's defaults (``--threads auto``, the thread governor,
and one data-loading worker beside the training process) and two baselines: loading in the training process
(``--workers 0``, the recipe before) with ``auto`` and with a fixed thread count (torch's default, what runs did
before the governor). One JSON object on stdout.

    python benchmarks/train_under_load.py [--minutes 1.5] [--competitors 2] [--out /tmp/hccepose-load]

The object is a mesh the project does not ship (a trimesh torus with vertex colours that vary around it, so
its appearance fixes its pose), written by ``hccepose models`` and rendered by ``hccepose synth`` (cached in
``--out``). Each run trains for ``--minutes`` (a time budget, so the step count measures the speed) with its
own run folder; ``ratio_to_idle`` is a run's steps over the idle run's steps with the same settings, and
``*_over_*`` compare settings under load.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
from pathlib import Path


def _busy_loop() -> None:
    while True:
        pass


def make_dataset(out: Path) -> Path:
    """A torus mesh in mm and a small train_pbr split of it (cached)."""
    import numpy as np
    import trimesh

    root = out / "dataset"
    if (root / "train_pbr").is_dir():
        return root
    mesh = trimesh.creation.torus(major_radius=40.0, minor_radius=14.0, major_sections=48, minor_sections=24)
    angle = np.arctan2(mesh.vertices[:, 1], mesh.vertices[:, 0])
    colours = np.stack([127 + 120 * np.cos(angle), 127 + 120 * np.sin(angle), 90 + 80 * (mesh.vertices[:, 2] > 0)],
                       axis=1)
    mesh.visual.vertex_colors = np.c_[colours.clip(0, 255), np.full(len(colours), 255)].astype(np.uint8)
    out.mkdir(parents=True, exist_ok=True)
    mesh.export(out / "torus.ply")
    hccepose = [sys.executable, "-m", "hccepose.cli"]
    subprocess.run([*hccepose, "models", "--meshes", str(out / "torus.ply"), "--out", str(root / "models")],
                   check=True, stdout=sys.stderr)
    subprocess.run([*hccepose, "synth", "--models", str(root / "models"), "--out", str(root), "--split", "train_pbr",
                    "--scenes", "8", "--images-per-scene", "10", "--seed", "1", "--placement", "resting",
                    "--no-progress"], check=True, stdout=sys.stderr)
    return root


def train_steps(root: Path, run_dir: Path, minutes: float, threads: str, workers: int | None, competitors: int
                ) -> dict:
    """Steps of one time-budgeted CPU-recipe run beside ``competitors`` busy loops (``workers`` None: the
    recipe's)."""
    busy = [mp.get_context("spawn").Process(target=_busy_loop, daemon=True) for _ in range(competitors)]
    for proc in busy:
        proc.start()
    try:
        cmd = [sys.executable, "-m", "hccepose.cli", "train", "--dataset", str(root), "--obj-id", "1", "--recipe",
               "cpu", "--minutes", str(minutes), "--iterations", "1000000", "--out", str(run_dir), "--threads",
               threads, "--no-progress", "--no-tensorboard", "--checkpoint-interval", "100000"] + \
            ([] if workers is None else ["--workers", str(workers)])
        env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
        out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    finally:
        for proc in busy:
            proc.terminate()
    summary = json.loads(out.strip().splitlines()[-1])
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    end = next(r for r in reversed(records) if r["kind"] == "end")
    return {"threads": threads, "workers": "recipe" if workers is None else workers, "competitors": competitors,
            "steps": summary["steps"],
            "steps_per_s": round(summary["steps"] / summary["seconds"], 3), "governor": end["threads"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=1.5)
    ap.add_argument("--competitors", type=int, default=2)
    ap.add_argument("--fixed-threads", default=str(os.cpu_count() or 2), help="the fixed setting to compare")
    ap.add_argument("--out", default="/tmp/hccepose-load")
    args = ap.parse_args()
    out = Path(args.out)
    root = make_dataset(out)
    settings = {"recipe": ("auto", None), "auto_workers0": ("auto", 0), "fixed_workers0": (args.fixed_threads, 0)}
    runs = {}
    for name, (threads, workers) in settings.items():
        for competitors in (0, args.competitors):
            run_dir = out / f"run_{name}_{competitors}"
            if run_dir.exists():
                import shutil

                shutil.rmtree(run_dir)
            runs[name, competitors] = train_steps(root, run_dir, args.minutes, threads, workers, competitors)
    for (name, _), r in runs.items():
        r["setting"] = name
        r["ratio_to_idle"] = round(r["steps"] / runs[name, 0]["steps"], 3)
    loaded = {name: runs[name, args.competitors]["steps"] for name in settings}
    result = {"minutes": args.minutes, "competitors": args.competitors, "cores": os.cpu_count(),
              "runs": list(runs.values()),
              "recipe_over_auto_workers0_under_load": round(loaded["recipe"] / loaded["auto_workers0"], 3),
              "recipe_over_fixed_workers0_under_load": round(loaded["recipe"] / loaded["fixed_workers0"], 3),
              "recipe_loaded_over_fixed_workers0_idle": round(loaded["recipe"] / runs["fixed_workers0", 0]["steps"],
                                                              3)}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
