"""Cold start of ``hccepose predict``: seconds from a fresh ``python`` process to the first image's poses written,
in fresh subprocesses, one JSON object on stdout.

Each run is ``hccepose predict --image IMG --K ... --boxes BOXES --checkpoints X --out DIR --no-coords`` (the
first test image of ``--dataset`` with its GT boxes) in a new process whose numba cache is ``NUMBA_CACHE_DIR``:

- ``empty_cache``: a new, empty cache folder: the first ``predict`` of a fresh install without ``hccepose
  warmup`` (numba compiles the PnP's kernels);
- ``warmup``: ``hccepose warmup`` into a new folder (the README's install step; its seconds are the install's);
- ``warm_cache``: ``predict`` with the cache that ``warmup`` wrote: the first ``predict`` after the install.

Each of torch (``--checkpoint``) and onnxruntime (its ``hccepose export``, ``--runtime onnxruntime``). Per run:
``wall_s`` (the process, interpreter start to exit), ``imports_s`` (the CLI and predict's module imports),
``first_image_ms`` (predict's own figure for the image), whether torch / torchvision were imported, and how many
numba kernel signatures were compiled (cache misses) and loaded (hits).

``--baseline-src DIR``: the same warm-cache runs with another checkout's ``src`` first on ``PYTHONPATH`` (e.g.
``git archive COMMIT src | tar -x -C DIR``: the code before a change), measured in this run beside the current
code; its cache is filled by one untimed run first. ``--repeats N``: the warm runs N times (median reported).

Usage: ``python benchmarks/cold_start.py --checkpoint RUN --dataset DS [--baseline-src DIR] [--threads 1]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_DRIVER = """
import json, sys, time
t0 = time.perf_counter()
from hccepose import cli
import hccepose.cli.predict
t1 = time.perf_counter()
code = cli.main(sys.argv[1:])
t2 = time.perf_counter()
hits = misses = 0
try:
    from numba.core.registry import CPUDispatcher
    for name, module in list(sys.modules.items()):
        if name.startswith("hccepose.") and module is not None:
            for value in vars(module).values():
                if isinstance(value, CPUDispatcher) and value.__module__ == name:
                    hits += sum(value.stats.cache_hits.values())
                    misses += sum(value.stats.cache_misses.values())
except ImportError:
    pass
print("COLD " + json.dumps({"code": code, "imports_s": t1 - t0, "main_s": t2 - t1, "torch": "torch" in sys.modules,
                            "torchvision": "torchvision" in sys.modules, "numba_compiled": misses,
                            "numba_loaded": hits}))
"""


def _prepare(args: argparse.Namespace, work: Path) -> dict:
    """The image, K and GT boxes of the split's first image, and the checkpoint's ONNX export, under ``work``."""
    from hccepose.bop import BopDataset
    from hccepose.detect.boxes import GTBoxes
    from hccepose.inference.estimator import resolve_checkpoint
    from hccepose.model.checkpoint import load_checkpoint
    from hccepose.model.export import export_pose_network

    split = BopDataset(args.dataset).split(args.split)
    sid = split.scene_ids[0]
    scene = split.scene(sid)
    im = scene.image_ids[0]
    K = scene.camera(im).K
    ckpt = load_checkpoint(resolve_checkpoint(args.checkpoint))
    boxes = [{"obj_id": d.obj_id, "bbox": list(d.bbox), "score": d.score}
             for d in GTBoxes(split, [ckpt.obj_id]).detections(sid, im)]
    (work / "boxes.json").write_text(json.dumps(boxes))
    onnx = work / "model.onnx"
    export_pose_network(ckpt, onnx)
    return {"image": str(scene.rgb_path(im)), "K": f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}",
            "boxes": str(work / "boxes.json"), "n_boxes": len(boxes), "torch": str(args.checkpoint),
            "onnxruntime": str(onnx)}


def _run(cmd: list[str], cache: Path, threads: int, src: Path | None = None) -> tuple[float, str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "OMP_NUM_THREADS": str(threads)}
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(src), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    t = time.perf_counter()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:4])} ... failed ({res.returncode}): {res.stderr[-2000:]}")
    return wall, res.stdout


def _predict(runtime: str, inputs: dict, out: Path, cache: Path, threads: int, src: Path | None = None) -> dict:
    argv = ["predict", "--image", inputs["image"], "--K", inputs["K"], "--boxes", inputs["boxes"], "--checkpoints",
            inputs[runtime], "--out", str(out), "--no-coords", "--runtime", runtime]
    wall, stdout = _run([sys.executable, "-c", _DRIVER, *argv], cache, threads, src)
    info = json.loads(next(line[5:] for line in stdout.splitlines() if line.startswith("COLD ")))
    median = next((line for line in stdout.splitlines() if "median per image" in line), "")
    first_ms = float(median.split("median per image ")[1].split(" ms")[0]) if median else None
    return {"wall_s": round(wall, 2), "imports_s": round(info["imports_s"], 2), "main_s": round(info["main_s"], 2),
            "first_image_ms": first_ms, "torch": info["torch"], "torchvision": info["torchvision"],
            "numba_compiled": info["numba_compiled"], "numba_loaded": info["numba_loaded"]}


def _median_runs(runs: list[dict]) -> dict:
    out = dict(runs[len(runs) // 2])
    for key in ("wall_s", "imports_s", "main_s"):
        out[key] = round(statistics.median(r[key] for r in runs), 2)
    out["wall_s_all"] = [r["wall_s"] for r in runs]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="a trained pose run (or its best.pt)")
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--threads", type=int, default=1, help="OMP_NUM_THREADS of the runs")
    p.add_argument("--repeats", type=int, default=3, help="warm-cache runs per configuration (median)")
    p.add_argument("--baseline-src", type=Path, help="a checkout's folder holding src/hccepose: the baseline code")
    p.add_argument("--skip-empty", action="store_true", help="leave out the empty-cache runs (each compiles)")
    args = p.parse_args()
    result: dict = {"load_start": [round(v, 2) for v in os.getloadavg()], "threads": args.threads,
                    "python": sys.version.split()[0]}
    with tempfile.TemporaryDirectory(prefix="hccepose-cold-") as tmp:
        work = Path(tmp)
        inputs = _prepare(args, work)
        result["boxes"] = inputs["n_boxes"]
        interp, _ = _run([sys.executable, "-c", "pass"], work / "cache-none", args.threads)
        result["python_start_s"] = round(interp, 2)
        runtimes = ("torch", "onnxruntime")
        if not args.skip_empty:
            result["empty_cache"] = {rt: _predict(rt, inputs, work / f"out-empty-{rt}", work / f"cache-empty-{rt}",
                                                  args.threads) for rt in runtimes}
        warm = work / "cache-warm"
        wall, stdout = _run([sys.executable, "-m", "hccepose.cli", "warmup"], warm, args.threads)
        result["warmup"] = {"wall_s": round(wall, 2), "output": stdout.strip()}
        result["warm_cache"] = {rt: _median_runs([_predict(rt, inputs, work / f"out-warm-{rt}-{k}", warm,
                                                           args.threads) for k in range(args.repeats)])
                                for rt in runtimes}
        if args.baseline_src is not None:
            src = args.baseline_src.resolve() / "src"
            if not (src / "hccepose").is_dir():
                raise SystemExit(f"--baseline-src: {src / 'hccepose'} is not a folder")
            base = {}
            for rt in runtimes:
                _predict(rt, inputs, work / f"out-base-fill-{rt}", warm, args.threads, src)  # fills its cache
                base[rt] = _median_runs([_predict(rt, inputs, work / f"out-base-{rt}-{k}", warm, args.threads, src)
                                         for k in range(args.repeats)])
            result["baseline_warm_cache"] = base
            result["baseline_src"] = str(src)
    result["load_end"] = [round(v, 2) for v in os.getloadavg()]
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
