#!/usr/bin/env bash
# Thirteenth session, run S: the next-arrival stage (observation spec 6), as run (two scripts, in order).
# --- /work/runS/collect.sh
# The next-arrival stage's data (observation spec 6): scripted clean + DART on the fixed scenarios and generated
# maps, DAgger episodes of the bundled model Q (spec 5; its own observations, the dataset's spec 6 recorded).
set -e
cd /tmp/runtreeS
. /work/main/.venv/bin/activate
export SDL_VIDEODRIVER=dummy OMP_NUM_THREADS=1 PYTHONPATH=/tmp/runtreeS
MAPS=left_turn:random,right_turn:random,straight:random
DART_NOISE="--noise 0.1 --noise-steer 0.06 --noise-correlation-s 0.5"
Q=/tmp/runtreeS/stage_sumo/models/stage_cpu.pt
O="--workers 2 --no-progress --out /work/runS/data"
s() { echo "[$(date +%T)] $*"; }
s clean; stage-sumo collect --driver mixed --scenario all --episodes 80 --seed 40 $O
s dart; stage-sumo collect --driver mixed --scenario all --episodes 50 --seed 41 $DART_NOISE $O
s maps; stage-sumo collect --driver mixed --scenario "$MAPS" --episodes 100 --seed 42 $O
s dart maps; stage-sumo collect --driver mixed --scenario "$MAPS" --episodes 50 --seed 43 $DART_NOISE $O
s dagger all; stage-sumo collect --driver policy --checkpoint $Q --expert mixed --scenario all --episodes 40 --seed 44 $O
s dagger maps; stage-sumo collect --driver policy --checkpoint $Q --expert mixed --scenario "$MAPS" --episodes 40 --seed 45 $O
s dagger left turns; stage-sumo collect --driver policy --checkpoint $Q --expert mixed --scenario left_turn,left_turn:random --episodes 80 --seed 46 $O
s dagger straight; stage-sumo collect --driver policy --checkpoint $Q --expert mixed --scenario straight,straight:random --episodes 40 --seed 47 $O
s done

# --- /work/runS/train.sh
# Run S (thirteenth session): Q widened onto observation spec 6 (the next priority arrival), 2,000 steps
# (cosine) on the next-arrival stage's data; compared with Q on block 160000.
set -euo pipefail
RUN=/work/runS
cd /tmp/runtreeS
export PYTHONPATH=/tmp/runtreeS OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
Q=/tmp/runtreeS/stage_sumo/models/stage_cpu.pt
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
stamp score
[ -f $RUN/pairs/pairs.parquet ] || stage-sumo score $RUN/data --pairs 100000 --out $RUN/pairs --seed 0
stamp train
[ -f $RUN/ckptS/last.pt ] || stage-sumo train $RUN/data --pairs $RUN/pairs/pairs.parquet --out $RUN/ckptS --config $RUN/train.yaml --seed 0 --max-steps 2000 --init-from $Q --no-progress
stamp interpolate
[ -f $RUN/QS05.pt ] || python -m training.interpolate $Q $RUN/ckptS/snapshots/step_002000.pt $RUN/data --pairs $RUN/pairs/pairs.parquet --alpha 0.5 --out $RUN/QS05.pt
stamp compare
BLOCK=160000 $RUN/cmp.sh S2000=$RUN/ckptS/snapshots/step_002000.pt QS05=$RUN/QS05.pt
stamp done

# --- the shield (/work/runT/cmp.sh: block 160000 as /work/runS/cmp.sh, with --shield)
BLOCK=160000 /work/runT/cmp.sh Qshield=stage_sumo/models/stage_cpu.pt
# then (after 2a04b0e: the merge clear point, the hold inside the stop margin), /work/runT/chain.sh in /tmp/runtreeT:
#   BLOCK=160000 /work/runT/cmp.sh Qshield=stage_sumo/models/stage_cpu.pt
#   stage-sumo eval --checkpoint stage_sumo/models/stage_cpu.pt --seeds 20 --imitation-episodes 0 \
#     --scenario left_turn,right_turn,straight,left_turn:random,right_turn:random,straight:random --workers 2 \
#     --torch-threads 1 --execute controls --aggressiveness 0.5 --shield --no-progress --out eval-Q-give-way-shield-20seeds
#   python scripts/measure_left_turn_yield.py --seeds 20 --shield --json left_turn_yield_Q_give_way_shield_seeds100000-100019.json
BLOCK=180000 /work/runT/cmp.sh Qshield=stage_sumo/models/stage_cpu.pt   # a second block, after the eval seeds
