#!/usr/bin/env bash
# Same seeds, same numbers: the figures a refactor must leave unchanged, written to OUT for a diff between two
# checkouts. Usage: benchmarks/identity_check.sh OUT [FIXED_RESULTS_CSV]
#   OUT/pnp.json            python benchmarks/pnp.py --quick --poses 4 (compare all but the *_ms timings)
#   OUT/train_metrics.json  a 30-step lite run's metrics.jsonl without its wall-clock fields
#   OUT/scores.json         hccepose eval of FIXED_RESULTS_CSV (default: the first run's own results CSV)
# One thread (OMP_NUM_THREADS=1): the thread count changes the floating-point sums of training.
set -euo pipefail
O=$1
mkdir -p "$O"
export OMP_NUM_THREADS=1
D="$O/ds"
if [ ! -d "$D/test" ]; then
  hccepose synth --objects drill --out "$D" --split train_pbr --scenes 2 --images-per-scene 4 --seed 1 --no-progress --width 320 --height 240
  hccepose synth --objects drill --out "$D" --split test --scenes 1 --images-per-scene 3 --seed 2 --no-progress --width 320 --height 240
fi
python "$(dirname "$0")/pnp.py" --quick --poses 4 > "$O/pnp.json"
rm -rf "$O/run" "$O/pred"
hccepose train --dataset "$D" --obj-id 1 --preset lite --iterations 30 --batch-size 4 --workers 0 --out "$O/run" \
  --no-progress --seed 3 --no-amp --val-split test --val-interval 15
python - "$O" <<'PY'
import json, sys
recs = [json.loads(line) for line in open(f"{sys.argv[1]}/run/metrics.jsonl")]
keep = [{k: v for k, v in r.items() if k not in ("samples_per_s", "elapsed_s", "seconds")} for r in recs]
json.dump(keep, open(f"{sys.argv[1]}/train_metrics.json", "w"), indent=1, sort_keys=True)
PY
hccepose predict --dataset "$D" --split test --checkpoints "$O/run" --gt-boxes --out "$O/pred"
RESULTS=${2:-$(ls "$O"/pred/*.csv)}
hccepose eval --dataset "$D" --split test --results "$RESULTS" --out "$O/scores.json"
