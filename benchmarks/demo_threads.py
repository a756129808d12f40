"""The demo's two trainings (the detector's ``cpu`` preset and the pose network's ``cpu`` recipe) under each
thread setting, on an idle machine and beside one CPU-bound program: steps/s, its ratio to idle, and whether
the run's numbers repeat. One JSON object on stdout.

    python benchmarks/demo_threads.py [--detector-steps 30] [--pose-steps 80] [--options 2 2-passive 1 auto]

Options (each run is a fresh process, so the OpenMP variables are set before torch starts):

- ``2``: two torch threads, libgomp's default waiting (threads spin for a while at each barrier);
- ``2-passive``: two threads with ``OMP_WAIT_POLICY=PASSIVE`` (a thread that waits at a barrier sleeps at once
  and gives its core to whichever thread, of ours or another program, is runnable);
- ``2-spin10k``: two threads that spin 10,000 rounds (``GOMP_SPINCOUNT``, libgomp's; its default is 300,000)
  before they sleep;
- ``1``: one thread; ``1+loader``: one thread and one data-loading process;
- ``auto``: the thread governor (core.threads), which switches between 2 and 1 by measured rate.

Each run trains ``--warmup`` steps (kernel compilation, not counted) then the counted steps, through the public
trainers, on a small synthetic split of the demo's object. ``final_loss`` is the last logged loss of the counted
run: equal values for one option idle and loaded say that its numbers do not depend on the load.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

OPTIONS = {"2": (2, {}, 0), "2-passive": (2, {"OMP_WAIT_POLICY": "PASSIVE"}, 0),
           "2-spin10k": (2, {"GOMP_SPINCOUNT": "10000"}, 0), "1": (1, {}, 0),
           "1+loader": (1, {}, 1), "auto": ("auto", {}, 0)}


def _busy_loop() -> None:
    while True:
        pass


def _last_loss(run_dir: Path) -> float | None:
    losses = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    values = [r["loss"] for r in losses if r.get("kind") == "train" and "loss" in r]
    return values[-1] if values else None


def child(what: str, dataset: Path, out: Path, steps: int, warmup: int, threads: str, workers: int) -> dict:
    """Run in a fresh process: the warm-up run, then the counted run; steps/s of the counted one."""
    if what == "detector":
        from hccepose.train import DetectorTrainConfig
        from hccepose.train.detector import train_detector

        n = None if threads == "auto" else int(threads)
        common = {"dataset": str(dataset), "preset": "cpu", "threads": n, "amp": False, "progress": False,
                  "tensorboard": False, "workers": workers, "seed": 1}
        train_detector(DetectorTrainConfig(out=str(out / "warm"), iterations=warmup, **common))
        cfg = DetectorTrainConfig(out=str(out / "run"), iterations=steps, log_interval=5, **common)
        t0 = time.perf_counter()
        train_detector(cfg)
    else:
        from hccepose.train import TrainConfig, recipe, train

        base = TrainConfig.from_dict({**recipe("cpu"), "dataset": str(dataset), "obj_id": 1, "out": str(out / "warm"),
                                      "iterations": warmup, "progress": False, "tensorboard": False,
                                      "threads": threads, "amp": False, "val_pnp": False, "workers": workers,
                                      "seed": 1})
        train(base)
        cfg = base.replace(out=str(out / "run"), iterations=steps, log_interval=10)
        t0 = time.perf_counter()
        train(cfg)
    seconds = time.perf_counter() - t0
    return {"steps_per_s": round(steps / seconds, 3), "seconds": round(seconds, 1),
            "final_loss": _last_loss(out / "run")}


def measure(what: str, option: str, competitors: int, dataset: Path, out: Path, steps: int, warmup: int) -> dict:
    threads, env_extra, workers = OPTIONS[option]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env.update(env_extra)
    busy = [mp.get_context("spawn").Process(target=_busy_loop, daemon=True) for _ in range(competitors)]
    for proc in busy:
        proc.start()
    try:
        cmd = [sys.executable, __file__, "--child", what, "--dataset", str(dataset), "--out", str(out),
               "--steps", str(steps), "--warmup", str(warmup), "--threads", str(threads), "--workers", str(workers)]
        stdout = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    finally:
        for proc in busy:
            proc.terminate()
    return {"what": what, "option": option, "competitors": competitors, **json.loads(stdout.strip().splitlines()[-1])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--detector-steps", type=int, default=30)
    ap.add_argument("--pose-steps", type=int, default=80)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--options", nargs="+", choices=tuple(OPTIONS), default=["2", "2-passive", "1", "auto"])
    ap.add_argument("--what", nargs="+", choices=("detector", "pose"), default=["detector", "pose"])
    ap.add_argument("--child", choices=("detector", "pose"), help=argparse.SUPPRESS)
    ap.add_argument("--dataset", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--threads", help=argparse.SUPPRESS)
    ap.add_argument("--workers", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child, Path(args.dataset), Path(args.out), args.steps, args.warmup, args.threads,
                               args.workers)))
        return
    sys.path.insert(0, str(Path(__file__).parent))
    from train_profile import cpu_record, make_dataset

    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        dataset = make_dataset(Path(tmp) / "ds")
        for what in args.what:
            steps = args.detector_steps if what == "detector" else args.pose_steps
            for option in args.options:
                for competitors in (0, 1):
                    out = Path(tmp) / f"{what}-{option}-{competitors}"
                    runs.append(measure(what, option, competitors, dataset, out, steps, args.warmup))
                    print(json.dumps(runs[-1]), file=sys.stderr)
    idle = {(r["what"], r["option"]): r for r in runs if r["competitors"] == 0}
    for r in runs:
        base = idle[r["what"], r["option"]]
        r["ratio_to_idle"] = round(r["steps_per_s"] / base["steps_per_s"], 3)
        r["ratio_to_first_option_idle"] = round(r["steps_per_s"] / idle[r["what"], args.options[0]]["steps_per_s"], 3)
        r["same_loss_as_idle"] = r["final_loss"] == base["final_loss"]
    print(json.dumps({"cpu": cpu_record(2), "detector_steps": args.detector_steps, "pose_steps": args.pose_steps,
                      "runs": runs}, indent=1))


if __name__ == "__main__":
    main()
