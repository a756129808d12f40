"""Where a training step's time goes, for the demo's two networks on this CPU: one JSON object on stdout.

For the pose network (the ``cpu`` recipe: lite at 64 px, 4 levels, batch 32, one loader worker) and the
detector (its ``cpu`` preset, batch 16), ``--steps`` real training steps run through the public trainers
(``train.train`` / ``train.train_detector``) on a small synthetic dataset, under ``torch.profiler``:

- ``steps_per_s``: over the profiled run, its set-up and final checkpoint included (so use enough steps);
  a separate ``--warmup``-step run before it compiles the kernels and is not counted;
- ``top_ops``: the operators with the most self CPU time (ms per step, share of the step);
- ``data_ms_per_step``: time the training process waits for the next batch (the DataLoader's ``__next__``);
- ``optimizer_ms_per_step``: Adam's step; ``backward_ms_per_step``: the autograd engine's share;
- ``gflops_per_step`` (forward + backward of one batch, counted by ``torch.utils.flop_counter``) and
  ``achieved_gflop_s`` against ``peak_gflop_s``: a float32 matmul of 1024 x 1024 in the same run and thread
  count (what this CPU's float32 kernels reach), and their ratio ``share_of_peak``.

``--precision`` ``float32`` (default) or ``bf16`` (autocast, only on a CPU with native bfloat16: AMX /
AVX512-BF16). ``ONEDNN_MAX_CPU_ISA=AVX2`` set before the run gives an AVX2-only machine's kernels on a newer
CPU. The ``cpu`` record names the model, the ISA flags that matter and the thread count.

Usage: ``python benchmarks/train_profile.py [--steps 30] [--threads 2] [--what pose detector]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

ISA_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")


def cpu_record(threads: int) -> dict:
    """The CPU's model name, the ISA flags that decide torch's CPU kernels, the thread count and oneDNN's cap."""
    flags: set[str] = set()
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and model == "unknown":
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    except OSError:
        pass
    return {"model": model, "isa": [f for f in ISA_FLAGS if f in flags], "threads": threads,
            "ONEDNN_MAX_CPU_ISA": os.environ.get("ONEDNN_MAX_CPU_ISA")}


def peak_gflop_s(seconds: float = 2.0, n: int = 1024) -> float:
    """GFLOP/s of repeated float32 n x n matmuls (2 n^3 FLOPs each) for about ``seconds``."""
    import torch

    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    count, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a @ b
        count += 1
    return 2 * n**3 * count / (time.perf_counter() - t0) / 1e9


def make_dataset(root: Path) -> Path:
    """A small synthetic training split of the demo's object (the demo's image size)."""
    subprocess.run(["hccepose", "synth", "--objects", "drill", "--out", str(root), "--split", "train_pbr",
                    "--scenes", "2", "--images-per-scene", "12", "--seed", "1", "--no-progress"], check=True,
                   stdout=subprocess.DEVNULL)
    return root


def _summarise(prof, steps: int, seconds: float) -> dict:  # noqa: ANN001
    """ms per step of the top operators, the data wait, the optimizer and backward from a profiler run."""
    events = prof.key_averages()
    total_ms = seconds * 1e3 / steps

    def ms(pattern: str) -> float:
        return sum(e.cpu_time_total for e in events if pattern in e.key) / 1e3 / steps

    top = sorted(events, key=lambda e: e.self_cpu_time_total, reverse=True)[:12]
    return {
        "ms_per_step": round(total_ms, 1),
        "data_ms_per_step": round(ms("DataLoader") if ms("DataLoader") else ms("dataloader"), 1),
        "optimizer_ms_per_step": round(ms("Optimizer.step"), 1),
        "backward_ms_per_step": round(ms("autograd::engine::evaluate_function"), 1),
        "top_ops": [{"op": e.key, "self_ms_per_step": round(e.self_cpu_time_total / 1e3 / steps, 2),
                     "share": round(e.self_cpu_time_total / 1e3 / steps / total_ms, 3)} for e in top],
    }


def _flops(net, x) -> float:  # noqa: ANN001
    """Forward + backward FLOPs of one batch."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        out = net(x)
        (out[0] if isinstance(out, (tuple, list)) else out).float().sum().backward()
    return counter.get_total_flops()


def profile_pose(dataset: Path, out: Path, steps: int, warmup: int, threads: int, amp: bool) -> dict:
    import torch
    from torch.profiler import ProfilerActivity, profile

    from hccepose.model import build_network
    from hccepose.train import TrainConfig, recipe, train
    from hccepose.train.setup import network_config

    base = TrainConfig.from_dict({**recipe("cpu"), "dataset": str(dataset), "obj_id": 1, "out": str(out / "w"),
                                  "iterations": warmup, "progress": False, "tensorboard": False,
                                  "threads": str(threads), "amp": amp, "val_pnp": False})
    train(base)  # warm-up: numba kernels, allocator, first batches
    cfg = base.replace(out=str(out / "p"), iterations=steps)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        t0 = time.perf_counter()
        train(cfg)
        seconds = time.perf_counter() - t0
    net_cfg = network_config(cfg)
    net = build_network(net_cfg).train()
    x = torch.randn(cfg.optim.batch_size, 3, net_cfg.input_size, net_cfg.input_size)
    flops = _flops(net, x)
    return {"steps": steps, "seconds": round(seconds, 2), "steps_per_s": round(steps / seconds, 3),
            "gflops_per_step": round(flops / 1e9, 2), "achieved_gflop_s": round(flops * steps / seconds / 1e9, 1),
            **_summarise(prof, steps, seconds)}


def profile_detector(dataset: Path, out: Path, steps: int, warmup: int, threads: int, amp: bool) -> dict:
    import torch
    from torch.profiler import ProfilerActivity, profile

    from hccepose.detect import build_detector, preset_config
    from hccepose.train import DetectorTrainConfig
    from hccepose.train.detector import train_detector

    common = {"dataset": str(dataset), "preset": "cpu", "threads": threads, "amp": amp, "progress": False,
              "tensorboard": False}
    train_detector(DetectorTrainConfig(out=str(out / "dw"), iterations=warmup, **common))
    cfg = DetectorTrainConfig(out=str(out / "dp"), iterations=steps, **common)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        t0 = time.perf_counter()
        train_detector(cfg)
        seconds = time.perf_counter() - t0
    net_cfg = preset_config("cpu", (1,))
    net = build_detector(net_cfg).train()
    crop = net_cfg.train_crop
    flops = _flops(net, torch.randn(cfg.batch_size, 3, crop, crop))
    return {"steps": steps, "seconds": round(seconds, 2), "steps_per_s": round(steps / seconds, 3),
            "gflops_per_step": round(flops / 1e9, 2), "achieved_gflop_s": round(flops * steps / seconds / 1e9, 1),
            **_summarise(prof, steps, seconds)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=30, help="profiled training steps per network")
    ap.add_argument("--warmup", type=int, default=5, help="steps of the warm-up run before the profiled one")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (the demo's fixed count)")
    ap.add_argument("--precision", choices=("float32", "bf16"), default="float32")
    ap.add_argument("--what", nargs="+", choices=("pose", "detector"), default=["pose", "detector"])
    args = ap.parse_args()
    import torch

    from hccepose.train.precision import cpu_has_fast_bf16

    torch.set_num_threads(args.threads)
    amp = args.precision == "bf16"
    if amp and not cpu_has_fast_bf16():
        raise SystemExit("--precision bf16: this CPU has no native bfloat16 (AMX / AVX512-BF16)")
    result: dict = {"cpu": cpu_record(args.threads), "precision": args.precision, "torch": torch.__version__,
                    "peak_gflop_s": round(peak_gflop_s(), 1)}
    with tempfile.TemporaryDirectory() as tmp:
        dataset = make_dataset(Path(tmp) / "ds")
        for what in args.what:
            fn = profile_pose if what == "pose" else profile_detector
            record = fn(dataset, Path(tmp) / what, args.steps, args.warmup, args.threads, amp)
            record["share_of_peak"] = round(record["achieved_gflop_s"] / result["peak_gflop_s"], 3)
            result[what] = record
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
