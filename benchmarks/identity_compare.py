"""Compare two folders written by ``benchmarks/identity_check.sh`` (two checkouts, same seeds) and print JSON:
for each output, whether it is identical once the fields that are not results (timings, paths) are left out.

    bash benchmarks/identity_check.sh /tmp/id_old            # in the old checkout
    bash benchmarks/identity_check.sh /tmp/id_new /tmp/id_old/pred/*.csv   # in the new one, eval on the old CSV
    python benchmarks/identity_compare.py /tmp/id_old /tmp/id_new

Exit status 1 when any output differs."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path
from typing import Any

#: fields that hold wall-clock times or the folder a run wrote to, not results
NOT_RESULTS = ("elapsed_s", "seconds", "samples_per_s", "eval_seconds", "dataset", "time")


def _strip(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in NOT_RESULTS and not k.endswith("_ms")}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def _csv_rows(folder: Path) -> list[dict[str, str]]:
    (path,) = sorted((folder / "pred").glob("*.csv"))
    with open(path, newline="") as f:
        return _strip(list(csv.DictReader(f)))


def compare(old: Path, new: Path) -> dict[str, bool]:
    """{output name: identical} for the PnP benchmark, the training metrics, the results CSV and eval's scores."""
    out = {name: _strip(json.loads((old / name).read_text())) == _strip(json.loads((new / name).read_text()))
           for name in ("pnp.json", "train_metrics.json", "scores.json")}
    out["results.csv"] = _csv_rows(old) == _csv_rows(new)
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    result = compare(Path(argv[0]), Path(argv[1]))
    print(json.dumps({"old": argv[0], "new": argv[1], "identical": result}, indent=1))
    return 0 if all(result.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
