"""One object's training in a worker process of :func:`hccepose.train.objects.train_objects` (one process per
GPU): ``python -m hccepose.train.worker REQUEST [resume]`` trains the TrainConfig that REQUEST holds (a config
file as :func:`hccepose.config.save_config` writes it), continuing from ``OUT/last.pt`` with ``resume``, and
prints the run's summary (:meth:`hccepose.train.loop.TrainResult.summary`) as the last line on stdout, as JSON.
Exit status 0 when the run completed or reached its time budget, 1 otherwise, 2 for a malformed command."""

from __future__ import annotations

import json
import logging
import sys

#: statuses of a run that is done (the others, "diverged" and "failed", are run again on resume)
FINISHED = ("completed", "time_budget")
#: the second argument that asks for a resumed run
RESUME = "resume"


def command(request: str, resume: bool) -> list[str]:
    """The command line of a worker for the config file ``request``."""
    return [sys.executable, "-m", __name__, str(request), *([RESUME] if resume else [])]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if len(argv) not in (1, 2) or argv[1:] not in ([], [RESUME]):
        print(__doc__, file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from hccepose.config import load_config
    from hccepose.train.config import TrainConfig
    from hccepose.train.loop import train

    result = train(load_config(argv[0], TrainConfig), resume=argv[1:] == [RESUME])
    print(json.dumps(result.summary()), flush=True)
    return 0 if result.status in FINISHED else 1


if __name__ == "__main__":
    raise SystemExit(main())
