#!/usr/bin/env bash
# The main job: set up, then run the benchmark with the offline reference controller.
# Extra arguments go to `recovlm run` (e.g. --episodes 3).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
for task in target-reach; do
  .venv/bin/recovlm run "$task" --policy reference --episodes 10 --seed 0 \
    --out "runs/reference/$task" --resume "$@"
done
