"""Training throughput on this machine: one JSON object on stdout.

- ``networks``: per preset (resnet34, effnet-b4, small, lite at their own input sizes) training samples/s of
  network + hierarchical loss + Adam step on random inputs (``--iterations`` timed steps after one warm-up;
  NHWC activations and fused Adam, as training),
  and the peak memory of that (CUDA: max allocated; CPU: growth of the process's peak RSS, each preset in its
  own subprocess so the figures do not mix).
- ``loader``: samples/s of the real data pipeline alone (JPEG read, DZI crop, augmentation, label rendering,
  codes) on a tiny synthetic dataset at 640x480, with 0 and 2 workers, at the default crop sizes (256 -> 128).
- ``loader_over_train``: loader samples/s (2 workers) / resnet34 training samples/s; > 1 means the loader keeps up.
- ``adam_step_ms``: one Adam step of the lite network's parameters, PyTorch's per-tensor loop (the baseline)
  against the fused kernel that training uses, and the ``speedup``.
- ``contention`` (CPU): lite training steps/s with 0, 1 and 2 competing CPU-bound processes (busy loops, one per
  core they take), with 1 and 2 torch threads, each in its own subprocess for ``--contention-seconds``;
  ``ratio_to_idle`` is each figure over the same thread count's idle figure. This is what a laptop or a shared
  machine does to a training run: OpenMP threads that spin-wait for each other collapse when one of them is
  descheduled.
- ``cpu_bf16``: on a CPU with native bfloat16 (``hccepose.train.precision.cpu_has_fast_bf16``), the same network steps
  under bfloat16 autocast (what ``amp`` does in training there) and ``speedup`` over float32 in the same run.

Usage: ``python benchmarks/train_speed.py [--batch-size 8] [--iterations 3] [--device cpu]
[--presets lite small]`` (resnet34 is always measured: the loader ratio needs it).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PRESET_NAMES = ("resnet34", "effnet-b4", "small", "lite")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # tests/tiny.py: the tiny dataset


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def bench_network(preset: str, batch_size: int, iterations: int, device_name: str, cpu_amp: bool = False,
                  seconds: float | None = None) -> dict:
    """Training samples/s of one preset; with ``seconds``, as many steps as fit in that time instead."""
    import torch

    from hccepose.model import PRESETS, HierarchicalLoss, build_network
    from hccepose.train.precision import adam_optimizer, autocast_context

    device = torch.device(device_name)
    cfg = PRESETS[preset]
    torch.manual_seed(0)
    base_rss = _rss_mb()
    net = build_network(cfg).to(device, memory_format=torch.channels_last).train()  # NHWC, as training
    loss_fn = HierarchicalLoss(cfg.scheme, cfg.levels).to(device)
    opt = adam_optimizer(net.parameters(), 2e-4, device)  # as training
    s, o, c = cfg.input_size, cfg.output_size, cfg.code_channels
    x = torch.randn(batch_size, 3, s, s, device=device).contiguous(memory_format=torch.channels_last)
    mask = (torch.rand(batch_size, o, o, device=device) > 0.5).float()
    codes = torch.rand(batch_size, c, o, o, device=device)
    use_amp = device.type == "cuda" or cpu_amp
    scaler = torch.amp.GradScaler("cuda", enabled=device.type == "cuda")
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)

    def step() -> None:
        with autocast_context(device, use_amp):
            out = net(x)
        loss, _ = loss_fn(out.float(), mask, codes, codes)
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()

    step()  # warm-up
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    t0 = time.perf_counter()
    if seconds is None:
        for _ in range(iterations):
            step()
    else:
        iterations = 0
        while time.perf_counter() - t0 < seconds:
            step()
            iterations += 1
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    dt = time.perf_counter() - t0
    peak = (torch.cuda.max_memory_allocated(device) / 2**20) if device.type == "cuda" else _rss_mb() - base_rss
    return {"input_size": s, "output_size": o, "batch_size": batch_size, "iterations": iterations,
            "seconds_per_step": round(dt / iterations, 4), "samples_per_s": round(batch_size * iterations / dt, 3),
            "peak_memory_mb": round(peak, 1), "memory_kind": "cuda_max_allocated" if device.type == "cuda"
            else "cpu_peak_rss_growth", "parameters_m": round(sum(p.numel() for p in net.parameters()) / 1e6, 2)}


def _busy_loop() -> None:
    while True:
        pass


def bench_contention(threads: int, competitors: int, seconds: float, batch_size: int) -> dict:
    """Lite training steps/s for ``seconds`` with ``threads`` torch threads beside ``competitors`` busy loops."""
    import multiprocessing as mp

    busy = [mp.get_context("spawn").Process(target=_busy_loop, daemon=True) for _ in range(competitors)]
    for proc in busy:
        proc.start()
    try:
        cmd = [sys.executable, __file__, "--one", "lite", "--batch-size", str(batch_size), "--seconds",
               str(seconds), "--threads", str(threads)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    finally:
        for proc in busy:
            proc.terminate()
    record = json.loads(out.strip().splitlines()[-1])
    return {"threads": threads, "competitors": competitors, "steps_per_s": round(1.0 / record["seconds_per_step"], 3)}


def bench_adam(device_name: str, steps: int = 50) -> dict:
    """Milliseconds per Adam step of the lite network's parameters: the per-tensor loop and the fused kernel."""
    import torch

    from hccepose.model import PRESETS, build_network

    device = torch.device(device_name)
    net = build_network(PRESETS["lite"]).to(device)
    for param in net.parameters():
        param.grad = torch.randn_like(param)
    out = {}
    for name, fused in (("loop", False), ("fused", True)):
        opt = torch.optim.Adam(net.parameters(), lr=1e-3, fused=fused)
        opt.step()  # state allocation
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t0 = time.perf_counter()
        for _ in range(steps):
            opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        out[name] = round((time.perf_counter() - t0) / steps * 1e3, 3)
    out["speedup"] = round(out["loop"] / out["fused"], 2)
    return out


def bench_loader(root: Path, workers: int, batch_size: int, batches: int) -> dict:
    import torch
    from tiny import TINY_OBJ_ID
    from torch.utils.data import DataLoader

    from hccepose.bop import BopDataset
    from hccepose.bop.models_dir import load_models_dir
    from hccepose.data import CropDataset, CropSettings, StepSampler, collect_instances, worker_init

    torch.set_num_threads(1)
    ds = BopDataset(root)
    meshes, infos = load_models_dir(ds.models_dir)
    inst = collect_instances(ds, "train_pbr", TINY_OBJ_ID)
    data = CropDataset(inst, meshes[TINY_OBJ_ID], infos[TINY_OBJ_ID], CropSettings(), seed=0)
    data[0]  # compile the renderer's kernels before forking workers
    sampler = StepSampler(len(data), batch_size, seed=0, total_steps=batches + 1)
    loader = DataLoader(data, batch_size=batch_size, sampler=sampler, num_workers=workers,
                        worker_init_fn=worker_init if workers else None, prefetch_factor=4 if workers else None)
    t_start = time.perf_counter()
    it = iter(loader)
    next(it)  # worker start-up and the first batch
    t0 = time.perf_counter()
    n = sum(len(b["image"]) for b in it)
    dt = time.perf_counter() - t0
    return {"workers": workers, "batch_size": batch_size, "samples": n, "samples_per_s": round(n / dt, 2),
            "startup_s": round(t0 - t_start, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--loader-batches", type=int, default=8)
    ap.add_argument("--presets", nargs="+", choices=PRESET_NAMES, default=list(PRESET_NAMES))
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: one preset in this process
    ap.add_argument("--cpu-amp", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, help=argparse.SUPPRESS)  # internal: time-boxed steps
    ap.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    ap.add_argument("--contention-seconds", type=float, default=20.0,
                    help="seconds per contention cell (0: skip the contention measurement)")
    args = ap.parse_args()
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    if args.one:
        print(json.dumps(bench_network(args.one, args.batch_size, args.iterations, args.device, args.cpu_amp,
                                       args.seconds)))
        return
    import torch

    from hccepose.train.precision import cpu_has_fast_bf16

    def run_one(preset: str, cpu_amp: bool = False) -> dict:
        cmd = [sys.executable, __file__, "--one", preset, "--batch-size", str(args.batch_size),
               "--iterations", str(args.iterations), "--device", args.device] + (["--cpu-amp"] if cpu_amp else [])
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        return json.loads(out.strip().splitlines()[-1])

    result: dict = {"device": args.device, "torch_threads": torch.get_num_threads(), "networks": {}}
    presets = list(dict.fromkeys(["resnet34", *args.presets]))
    for preset in presets:
        result["networks"][preset] = run_one(preset)
    result["adam_step_ms"] = bench_adam(args.device)
    if args.device == "cpu" and cpu_has_fast_bf16():
        result["cpu_bf16"] = {}
        for preset in presets:
            bf16 = run_one(preset, cpu_amp=True)
            bf16["speedup"] = round(bf16["samples_per_s"] / result["networks"][preset]["samples_per_s"], 2)
            result["cpu_bf16"][preset] = bf16
    if args.device == "cpu" and args.contention_seconds > 0:
        cells = [bench_contention(th, k, args.contention_seconds, 16) for th in (1, 2) for k in (0, 1, 2)]
        idle = {c["threads"]: c["steps_per_s"] for c in cells if c["competitors"] == 0}
        for c in cells:
            c["ratio_to_idle"] = round(c["steps_per_s"] / idle[c["threads"]], 3)
        result["contention"] = cells
    from tiny import tiny_dataset

    with tempfile.TemporaryDirectory() as tmp:
        root = tiny_dataset(Path(tmp) / "ds", {"train_pbr": 1}, images_per_scene=8, width=640, height=480,
                            distractors=3)
        result["loader"] = {f"workers_{w}": bench_loader(root, w, args.batch_size, args.loader_batches)
                            for w in (0, 2)}
    result["loader_over_train"] = round(result["loader"]["workers_2"]["samples_per_s"]
                                        / result["networks"]["resnet34"]["samples_per_s"], 2)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
