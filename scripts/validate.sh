#!/usr/bin/env bash
# Validation of configs on seeds never used in tuning: trains each config with 20 runs on
# seeds 1000..1019 (the tuned configs were tuned on seeds 0..4), then evaluates every run's
# saved policy greedily. Prints one summary line per config; the directories keep everything
# (summary.json, per-run metrics, eval.json).
#
#   scripts/validate.sh [OUT_DIR] [CONFIG...]     (default: checkpoints/validation, configs/tuned/*)
set -euo pipefail
PGRL=${PGRL:-pgrl}
OUT=${1:-checkpoints/validation}
shift || true
CONFIGS=("$@")
[ ${#CONFIGS[@]} -gt 0 ] || CONFIGS=(configs/tuned/*.json)
SEED=${SEED:-1000}
RUNS=${RUNS:-20}
for c in "${CONFIGS[@]}"; do
  name=$(basename "$c" .json)
  dir="$OUT/$name"
  if [ -f "$dir/config.json" ]; then "$PGRL" resume "$dir" -q; else
    "$PGRL" train -c "$c" --runs "$RUNS" --seed "$SEED" --out "$dir" -q; fi
  "$PGRL" eval "$dir" --greedy --json > "$dir/greedy.json"
  python3 - "$dir" <<'PY'
import json, sys
d = sys.argv[1]
s = json.load(open(d + "/summary.json"))
finals = [r["final_mean"] for r in s["runs"]]
g = json.load(open(d + "/greedy.json"))
print(f'{d}: final {s["final_mean"]:.2f} ± {s["final_std"]:.2f} over {len(finals)} runs, worst {min(finals):.2f}; greedy {json.dumps(g)[:400]}')
PY
done
