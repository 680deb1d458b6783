#!/usr/bin/env bash
# Runs L and M (2026-12-24, ninth session), as they ran (run.sh, then runM.sh); the data started as a copy of run K's.

# ---- run.sh
# Run L (2026-12-24, ninth session): a left-turn-heavy DAgger round of the bundled model (K2@2000) on run K's
# 1,840 episodes, warm-started from it for 1,000 steps with brake corrections x3; selection on 180 episodes.
set -euo pipefail
RUN=/work/runL
cd /tmp/runtreeL
export PYTHONPATH=/tmp/runtreeL OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
INIT=/tmp/runtreeL/stage_sumo/models/stage_cpu.pt
O="--workers 2 --no-progress --out $RUN/data"
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
stamp collect
stage-sumo collect --driver policy --checkpoint $INIT --expert mixed --scenario left_turn,left_turn:random --episodes 120 --seed 11 $O
stage-sumo collect --driver policy --checkpoint $INIT --expert mixed --scenario all --episodes 60 --seed 12 $O
stamp score
[ -f $RUN/pairs/pairs.parquet ] || stage-sumo score $RUN/data --pairs 100000 --out $RUN/pairs --seed 0
printf 'preset: cpu\ncorrection_weight: 3\ncorrection_threshold: 0.3\nbrake_correction_weight: 3\nlr_schedule: cosine\nnum_threads: 2\n' > $RUN/train.yaml
stamp train
stage-sumo train $RUN/data --pairs $RUN/pairs/pairs.parquet --out $RUN/ckpt --config $RUN/train.yaml --seed 0 --max-steps 1000 --init-from $INIT --no-progress
stamp select
cp $INIT $RUN/ckpt/snapshots/step_000000.pt
stage-sumo select $RUN/ckpt --seeds 6 --styles=-1,-0.5,0,0.5,1 --scenario left_turn,right_turn,straight,left_turn:random,right_turn:random,straight:random --workers 2 --no-progress
stamp done

# ---- runM.sh
# Run M: run L's data plus DAgger episodes of the bundled model on the right turns and straight roads (fixed and
# generated), so the left-turn episodes do not dominate the DAgger rows; same warm start, weights and steps as L.
set -euo pipefail
RUN=/work/runL
cd /tmp/runtreeL
export PYTHONPATH=/tmp/runtreeL OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
INIT=/tmp/runtreeL/stage_sumo/models/stage_cpu.pt
O="--workers 2 --no-progress --out $RUN/data"
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
stamp collect
stage-sumo collect --driver policy --checkpoint $INIT --expert mixed --scenario right_turn,straight,right_turn:random,straight:random --episodes 40 --seed 13 $O
stamp score
[ -f $RUN/pairsM/pairs.parquet ] || stage-sumo score $RUN/data --pairs 100000 --out $RUN/pairsM --seed 0
stamp train
stage-sumo train $RUN/data --pairs $RUN/pairsM/pairs.parquet --out $RUN/ckptM --config $RUN/train.yaml --seed 0 --max-steps 1000 --init-from $INIT --no-progress
stamp select
cp $INIT $RUN/ckptM/snapshots/step_000000.pt
stage-sumo select $RUN/ckptM --seeds 6 --styles=-1,-0.5,0,0.5,1 --scenario left_turn,right_turn,straight,left_turn:random,right_turn:random,straight:random --workers 2 --no-progress
stamp done
