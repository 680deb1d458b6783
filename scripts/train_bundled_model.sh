#!/usr/bin/env bash
# Reproduce the bundled default model (stage_sumo/models/stage_cpu.pt) with the project's own pipeline:
#   collect (mixed scripted drivers, all scenarios) -> score (rule pairs) -> train (cpu preset) -> bundle.
# Usage: scripts/train_bundled_model.sh [RUN_DIR]   (env: EPISODES per scenario, PAIRS, WORKERS, MAX_STEPS)
set -euo pipefail
RUN=${1:-runs/bundled}
EPISODES=${EPISODES:-120}
PAIRS=${PAIRS:-100000}
WORKERS=${WORKERS:-2}
mkdir -p "$RUN"
# --seed 0 is the base of hashed episode seeds (0-999,999); the checkpoint records its episode ids, and
# stage-sumo eval refuses any evaluation seed among them.
stage-sumo collect --driver mixed --scenario all --episodes "$EPISODES" --seed 0 --out "$RUN/data" --workers "$WORKERS"
stage-sumo score "$RUN/data" --pairs "$PAIRS" --out "$RUN/pairs" --seed 0
stage-sumo train "$RUN/data" --pairs "$RUN/pairs/pairs.parquet" --out "$RUN/ckpt" --config cpu --seed 0 \
    ${MAX_STEPS:+--max-steps "$MAX_STEPS"}
python "$(dirname "$0")/bundle_model.py" "$RUN"
