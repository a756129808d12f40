"""What one training step of the demo's two networks costs on this CPU, by batch size, input size, memory format
and ``torch.compile``: one JSON object on stdout.

Each variant times forward + backward + Adam on random inputs (a sum of squares as the loss: the networks'
own losses and data loading are not in it; ``benchmarks/train_profile.py`` has the whole step) for
``--steps`` steps after ``--warmup`` untimed ones, in this process, with ``--threads`` threads and passive
OpenMP waiting (what every ``hccepose`` command sets). The baseline (the demo's settings: the ``lite`` pose
network at batch 32 and 64 px, the detector's ``cpu`` preset at batch 16 and 192 px crops, channels_last) is
timed in the same run, so the ratios hold on a noisy machine.

Usage: ``python benchmarks/step_cost.py [--threads 2] [--steps 20] [--compile]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from train_profile import cpu_record  # noqa: E402

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch starts, as the CLI does

#: (network, batch, input side, channels_last): the baselines first
VARIANTS = (("pose", 32, 64, True), ("pose", 32, 64, False), ("pose", 16, 64, True), ("pose", 24, 64, True),
            ("detector", 16, 192, True), ("detector", 16, 192, False), ("detector", 8, 192, True),
            ("detector", 12, 192, True), ("detector", 16, 160, True), ("detector", 16, 128, True))


def build(network: str):  # noqa: ANN201
    from hccepose.detect.network import build_detector, preset_config
    from hccepose.model.network import PRESETS, build_network

    return build_network(PRESETS["lite"]) if network == "pose" else build_detector(preset_config("cpu", (1,)))


def steps_per_s(network: str, batch: int, side: int, channels_last: bool, steps: int, warmup: int,
                compiled: bool = False) -> float:
    """Training steps per second of one variant (random input of [batch, 3, side, side])."""
    import torch

    torch.manual_seed(0)
    net = build(network)
    x = torch.randn(batch, 3, side, side)
    if channels_last:
        net, x = net.to(memory_format=torch.channels_last), x.contiguous(memory_format=torch.channels_last)
    forward = torch.compile(net) if compiled else net
    opt = torch.optim.Adam(net.parameters(), 1e-3)

    def step() -> None:
        out = forward(x)
        loss = sum(o.float().square().mean() for o in (out if isinstance(out, tuple) else (out,)))
        opt.zero_grad()
        loss.backward()
        opt.step()

    for _ in range(warmup):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return steps / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=20, help="timed steps of the pose network (the detector: half)")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--compile", action="store_true", help="also torch.compile the two baselines")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    rows, base = [], {}  # base: network -> (steps/s, batch) of its first variant, the demo's settings
    for network, batch, side, cl in VARIANTS:
        steps = args.steps if network == "pose" else max(args.steps // 2, 1)
        rate = steps_per_s(network, batch, side, cl, steps, args.warmup)
        base_rate, base_batch = base.setdefault(network, (rate, batch))
        rows.append({"network": network, "batch": batch, "side": side, "channels_last": cl, "compiled": False,
                     "steps_per_s": round(rate, 3), "over_baseline": round(rate / base_rate, 3),
                     "samples_per_s_over_baseline": round(rate * batch / (base_rate * base_batch), 3)})
    if args.compile:
        for network, batch, side, cl in [next(v for v in VARIANTS if v[0] == n) for n in base]:
            t0 = time.perf_counter()
            steps = args.steps if network == "pose" else max(args.steps // 2, 1)
            rate = steps_per_s(network, batch, side, cl, steps, args.warmup, compiled=True)
            rows.append({"network": network, "batch": batch, "side": side, "channels_last": cl, "compiled": True,
                         "steps_per_s": round(rate, 3), "over_baseline": round(rate / base[network][0], 3),
                         "seconds_with_compiling": round(time.perf_counter() - t0, 1)})
    print(json.dumps({"cpu": cpu_record(args.threads), "torch": torch.__version__, "load": os.getloadavg(),
                      "variants": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
