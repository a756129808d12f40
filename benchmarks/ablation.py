"""What an ablation costs: one JSON object on stdout.

- ``cpu_parallel``: the CPU recipe's training (``--recipe cpu`` at the scale given by the flags) on a real
  dataset, ``--steps`` timed steps after ``--skip`` untimed ones, as one process with 1 thread, one with 2
  threads, and two processes with 1 thread each at the same time (aggregate steps/s): whether
  ``hccepose ablate --jobs 2 --threads 1`` beats ``--jobs 1 --threads 2`` on this machine, measured in one run.
- ``paper_scale``: the paper's setting (resnet34, 256 px in, 128 out, 8 levels, batch 24): the FLOPs of one
  training step (forward + backward of network and loss, counted by ``torch.utils.flop_counter``), the CPU's
  seconds per step here (``--paper-steps`` steps after one warm-up, random inputs), and the data pipeline's
  seconds per batch here (the real crops: image read, DZI, augmentation, label rendering; one process).
- ``gpu_estimate``: the paper-scale ``hccepose ablate --study all`` (5 networks x seeds x 50,000 steps) on one
  GPU, from those measurements and two stated assumptions (``--gpu-tflops``: the sustained mixed-precision
  throughput of a convolutional network on the GPU; ``--loader-workers``: data-loading processes beside it):
  a step takes max(FLOPs / throughput, data time / workers).

Usage: ``python benchmarks/ablation.py --dataset /tmp/demo_idle/dataset [--steps 40] [--paper-steps 2]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time

NETWORKS_ALL = 5  # hcce-h3, hcce-h1, hcce-h0, hbce-h3, cce-h3 (hccepose.ablate.arms.units)


def _train_steps_per_s(dataset: str, threads: int, steps: int, skip: int, out: str, batch: int) -> float:
    """Steps/s of the cpu recipe over ``steps`` steps after ``skip`` (from metrics.jsonl's elapsed times)."""
    from hccepose.train.config import TrainConfig, recipe
    from hccepose.train.loop import train

    cfg = TrainConfig.from_dict({**recipe("cpu"), "dataset": dataset, "obj_id": 1, "iterations": skip + steps,
                                 "batch_size": batch, "log_interval": skip if skip else steps, "threads": str(threads),
                                 "device": "cpu", "out": out, "progress": False, "tensorboard": False,
                                 "val_split": None, "checkpoint_interval": skip + steps + 1})
    times = {r["step"]: r["elapsed_s"] for r in train(cfg).history if r.get("kind") == "train"}
    return steps / (times[skip + steps] - times[skip])


def _child(args: argparse.Namespace) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        print(json.dumps({"steps_per_s": _train_steps_per_s(args.dataset, args.child_threads, args.steps, args.skip,
                                                            tmp, args.batch_size)}))


def _spawn(args: argparse.Namespace, threads: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, "--dataset", args.dataset, "--steps", str(args.steps), "--skip",
                             str(args.skip), "--batch-size", str(args.batch_size), "--child-threads", str(threads)],
                            stdout=subprocess.PIPE, env={"OMP_NUM_THREADS": str(threads), **_env()})


def _env() -> dict:
    import os

    return {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}


def _result(proc: subprocess.Popen) -> float:
    out, _ = proc.communicate()
    return json.loads(out.decode().strip().splitlines()[-1])["steps_per_s"]


def cpu_parallel(args: argparse.Namespace) -> dict:
    one = _result(_spawn(args, 1))
    two_threads = _result(_spawn(args, 2))
    pair = [_spawn(args, 1), _spawn(args, 1)]
    both = [_result(p) for p in pair]
    return {"steps": args.steps, "batch_size": args.batch_size, "one_process_1_thread": round(one, 3),
            "one_process_2_threads": round(two_threads, 3), "two_processes_1_thread_each": [round(v, 3) for v in both],
            "two_processes_aggregate": round(sum(both), 3),
            "aggregate_over_2_threads": round(sum(both) / two_threads, 3)}


def paper_scale(args: argparse.Namespace) -> dict:
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from hccepose.bop import BopDataset
    from hccepose.model.loss import HierarchicalLoss
    from hccepose.model.network import build_network
    from hccepose.train.config import TrainConfig
    from hccepose.train.setup import build_datasets, load_object, network_config

    torch.set_num_threads(args.threads)
    cfg = TrainConfig.from_dict({"dataset": args.dataset, "obj_id": 1, "device": "cpu", "workers": 0,
                                 "out": tempfile.mkdtemp(), "progress": False})
    net_cfg = network_config(cfg)
    net = build_network(net_cfg).to(memory_format=torch.channels_last)
    loss_fn = HierarchicalLoss(net_cfg.scheme, net_cfg.levels)
    opt = torch.optim.Adam(net.parameters(), lr=2e-4)
    dataset = BopDataset(args.dataset)
    mesh, info = load_object(dataset, 1)
    train_ds, _ = build_datasets(cfg, net_cfg, mesh, info, dataset)
    batch_size = cfg.optim.batch_size
    t0 = time.perf_counter()
    samples = [train_ds[i] for i in range(batch_size)]
    data_s = time.perf_counter() - t0
    batch = {k: torch.stack([s[k] for s in samples]) for k in ("image", "mask", "front_codes", "back_codes")}
    image = batch["image"].contiguous(memory_format=torch.channels_last)

    def step() -> None:  # as train.loop.train_step, in float32
        opt.zero_grad(set_to_none=True)
        loss, _ = loss_fn(net(image).float(), batch["mask"], batch["front_codes"], batch["back_codes"])
        loss.backward()
        opt.step()

    with FlopCounterMode(display=False) as counter:
        step()
    times = []
    for _ in range(args.paper_steps):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    flops = counter.get_total_flops()
    return {"preset": cfg.network.preset, "input_size": net_cfg.input_size,
            "levels": net_cfg.levels, "batch_size": batch_size, "train_gflop_per_step": round(flops / 1e9, 1),
            "cpu_threads": args.threads, "cpu_s_per_step": round(min(times), 2),
            "cpu_achieved_gflops": round(flops / 1e9 / min(times), 1),
            "data_s_per_batch_one_process": round(data_s, 2)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dataset", required=True)
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--skip", type=int, default=10)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--paper-steps", type=int, default=2)
    p.add_argument("--threads", type=int, default=2, help="threads of the paper-scale CPU step")
    p.add_argument("--gpu-tflops", type=float, default=60.0, help="assumed sustained mixed-precision TFLOP/s")
    p.add_argument("--loader-workers", type=int, default=12, help="assumed data-loading processes beside the GPU")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--iterations", type=int, default=50_000)
    p.add_argument("--child-threads", type=int, help=argparse.SUPPRESS)
    p.add_argument("--skip-parallel", action="store_true")
    p.add_argument("--skip-paper", action="store_true")
    args = p.parse_args()
    if args.child_threads:
        _child(args)
        return
    result: dict = {}
    if not args.skip_parallel:
        result["cpu_parallel"] = cpu_parallel(args)
    if args.skip_paper:
        print(json.dumps(result, indent=1))
        return
    paper = paper_scale(args)
    result["paper_scale"] = paper
    compute_s = paper["train_gflop_per_step"] / (args.gpu_tflops * 1e3)
    data_s = paper["data_s_per_batch_one_process"] / args.loader_workers
    step_s = max(compute_s, data_s)
    trainings = NETWORKS_ALL * args.seeds
    result["gpu_estimate"] = {
        "assumed_gpu_tflops": args.gpu_tflops, "assumed_loader_workers": args.loader_workers,
        "compute_s_per_step": round(compute_s, 4), "data_s_per_step": round(data_s, 4),
        "bound": "data" if data_s > compute_s else "compute", "s_per_step": round(step_s, 4),
        "hours_per_network": round(step_s * args.iterations / 3600, 2), "trainings": trainings,
        "hours_all_on_one_gpu": round(step_s * args.iterations * trainings / 3600, 1),
        "authors_reported_hours_per_network": "12-24 (50k-100k iterations; REFERENCE_FACTS)"}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
