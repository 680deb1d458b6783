#!/usr/bin/env bash
# Eleventh session, run P: is the 1,000-step fine-tune underfitting? N2's data (2,880 episodes: G's, + 290 DAgger
# episodes of G, + 240 of N), G's config, 3,000 steps (cosine) warm-started from G; selection on block 150000 among
# P@1000, P@2000, P@3000 (G and N measured there before).
set -euo pipefail
RUN=/work/runN
cd /tmp/runtreeN
export PYTHONPATH=/tmp/runtreeN OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
G=/tmp/runtreeN/stage_sumo/models/stage_cpu.pt
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
stamp train
[ -f $RUN/ckptP/last.pt ] || stage-sumo train $RUN/data --pairs $RUN/pairs2/pairs.parquet --out $RUN/ckptP --config $RUN/train.yaml --seed 0 --max-steps 3000 --init-from $G --no-progress
stamp select
rm -f $RUN/ckptP/snapshots/step_000500.pt $RUN/ckptP/snapshots/step_001500.pt $RUN/ckptP/snapshots/step_002500.pt
stage-sumo select $RUN/ckptP --seeds 6 --first-seed 150000 --styles=-1,-0.5,0,0.5,1 --scenario left_turn,right_turn,straight,left_turn:random,right_turn:random,straight:random --workers 2 --no-progress
stamp done
