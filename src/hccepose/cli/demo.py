"""``hccepose demo``: the whole pipeline on a built-in object."""

from __future__ import annotations

import argparse
import logging

from hccepose.demo import SCORE_SPLITS, DemoConfig, run_demo

#: the dataset-size flags (integers), in DemoConfig's names
SIZE_FIELDS = ("train_scenes", "val_scenes", "test_scenes", "images_per_scene", "test_images_per_scene", "width",
               "height", "batch_size")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = DemoConfig()
    parser.add_argument("--out", default=d.out, help=f"output folder (default ./{d.out})")
    parser.add_argument("--object", help="built-in object name (default: the asymmetric demo object)")
    parser.add_argument("--iterations", type=int, default=d.iterations,
                        help=f"pose training steps [{d.iterations}]")
    parser.add_argument("--detector-iterations", type=int, default=d.detector_iterations,
                        help=f"detector training steps [{d.detector_iterations}]")
    parser.add_argument("--no-detector-flip", dest="detector_flip", action="store_false",
                        help="detect on each image only, not also on its mirror (half the detector time, lower AP)")
    parser.add_argument("--minutes", type=float, default=None,
                        help="also a time budget for the pose training (stops at the earlier end; the scores then "
                             "depend on the machine's speed)")
    parser.add_argument("--score-split", choices=SCORE_SPLITS, default=d.score_split,
                        help="the split predicted and scored: test (held out, scored once) or val (to choose "
                             f"settings) [{d.score_split}]")
    parser.add_argument("--fresh", action="store_true",
                        help="remove OUT first (only a folder an earlier demo made) and rebuild everything")
    parser.add_argument("--device", default=d.device, help="cpu or cuda")
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--threads", default=d.threads,
                        help="CPU threads of training and predict: a fixed count (repeatable to the bit) or auto "
                             f"(the faster of torch's count and one, measured while running; not repeatable) "
                             f"[{d.threads}]")
    parser.add_argument("--workers", type=int, default=d.workers, help="processes for synthesis")
    parser.add_argument("--loader-workers", type=int, default=d.loader_workers,
                        help="data-loading processes while training (0: in the training process)")
    size = parser.add_argument_group("dataset size (the defaults fit the 25-minute target)")
    for name in SIZE_FIELDS:
        size.add_argument("--" + name.replace("_", "-"), type=int, default=getattr(d, name))


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    cfg = DemoConfig(out=args.out, object=args.object, iterations=args.iterations,
                     detector_iterations=args.detector_iterations, detector_flip=args.detector_flip,
                     minutes=args.minutes,
                     score_split=args.score_split, fresh=args.fresh, device=args.device, seed=args.seed,
                     workers=args.workers, loader_workers=args.loader_workers, threads=args.threads,
                     **{name: getattr(args, name) for name in SIZE_FIELDS})
    run_demo(cfg)
    return 0
