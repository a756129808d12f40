"""``python -m hccepose.ablate.worker REQUEST.json``: one (network, seed) unit of an ablation in its own process
(one per GPU, or per CPU worker); prints its result as one JSON line."""

from __future__ import annotations

import json
import logging
import sys


def main(argv: list[str]) -> int:
    from hccepose.ablate.runner import AblationConfig, run_unit

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    request = json.loads(open(argv[0]).read())
    fields = dict(request["config"])
    fields["studies"] = tuple(fields["studies"])
    if fields.get("checkpoints"):
        fields["checkpoints"] = tuple(fields["checkpoints"])
    cfg = AblationConfig(**fields)
    try:
        result = run_unit(cfg, request["base"], request["network"], request["seed"], request["variants"],
                          request["device"])
    except (ValueError, OSError, RuntimeError) as exc:
        result = {"network": request["network"], "seed": request["seed"], "status": "failed", "error": str(exc)}
        print(json.dumps(result), flush=True)
        return 1
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
