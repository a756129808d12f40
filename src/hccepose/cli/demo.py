"""``hccepose demo``: the whole pipeline on a built-in object."""

from __future__ import annotations

import argparse
import logging

from hccepose.demo import DemoConfig, run_demo


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = DemoConfig()
    parser.add_argument("--out", default=d.out, help=f"output folder (default ./{d.out})")
    parser.add_argument("--object", help="built-in object name (default: the asymmetric demo object)")
    parser.add_argument("--minutes", type=float, default=d.minutes, help="training budget in minutes")
    parser.add_argument("--fresh", action="store_true",
                        help="remove OUT first (only a folder an earlier demo made) and rebuild everything")
    parser.add_argument("--device", default=d.device, help="cpu or cuda")
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--threads", default=d.threads,
                        help="CPU threads of training and predict: auto (the faster of torch's count and one, "
                             "measured while running) or a fixed count (repeatable to the bit) [auto]")
    parser.add_argument("--workers", type=int, default=d.workers, help="processes for synthesis")
    parser.add_argument("--loader-workers", type=int, default=d.loader_workers,
                        help="data-loading processes while training (0: in the training process)")
    size = parser.add_argument_group("dataset size (defaults fit the 15-minute budget)")
    for name in ("train_scenes", "test_scenes", "images_per_scene", "test_images_per_scene", "width", "height",
                 "batch_size"):
        size.add_argument("--" + name.replace("_", "-"), type=int, default=getattr(d, name))


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    cfg = DemoConfig(out=args.out, object=args.object, minutes=args.minutes, fresh=args.fresh, device=args.device,
                     seed=args.seed, workers=args.workers, loader_workers=args.loader_workers,
                     train_scenes=args.train_scenes, test_scenes=args.test_scenes,
                     images_per_scene=args.images_per_scene,
                     test_images_per_scene=args.test_images_per_scene, width=args.width, height=args.height,
                     batch_size=args.batch_size, threads=args.threads)
    run_demo(cfg)
    return 0
