#!/usr/bin/env bash
# The main job: set up, then run the paper's protocol (configs/paper.yaml) with the offline
# reference controller and recoverer and the literal answerer (the ceiling of the words; no
# model, no network needed), and write the report.
# Extra arguments go to `recovlm bench` (e.g. --workers 1). The episodes and the Lego trials
# run in one simulation worker per core (RECOVLM_WORKERS overrides): the same seeds give the
# same records whatever the number of workers.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
out=runs/reference
.venv/bin/recovlm bench paper --policies "reference,literal:" --out "$out" --resume \
  --workers "${RECOVLM_WORKERS:-$(nproc)}" "$@"
.venv/bin/recovlm report "$out"
