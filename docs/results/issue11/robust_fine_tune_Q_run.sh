#!/usr/bin/env bash
# Twelfth session, run Q: the weights between G (bundled before) and P@2000 (3,000-step warm start from G on N2's data,
# long_warm_start_P_run.sh), at alpha 0.3 / 0.5 / 0.7 (python -m training.interpolate, WiSE-FT); compared on block
# 160000 (10 seeds, 300 episodes), the winner (0.5) on block 180000 beside G, then on the eval seeds once.
# The reproduction script does the same as robust_fine_tune_stage (scripts/train_bundled_model.sh).
# Step 1 (interp.sh; the bundled copy used --pairs /work/runN/pairs2/pairs.parquet too, for its validation metrics):
#   set -euo pipefail
#   RUN=/work/runQ
#   cd /tmp/runtreeQ
#   export PYTHONPATH=/tmp/runtreeQ OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
#   . /work/main/.venv/bin/activate
#   G=/tmp/runtreeQ/stage_sumo/models/stage_cpu.pt
#   P=/work/runN/ckptP/snapshots/step_002000.pt
#   start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
#   mkdir -p $RUN/ckptQ/snapshots
#   for a in ${ALPHAS:-0.5}; do
#     out=$RUN/ckptQ/snapshots/alpha_$a.pt
#     stamp "interpolate $a"
#     [ -f $out ] || python -m training.interpolate $G $P /work/runN/data --alpha $a --out $out
#   done
#   stamp done

# Step 2 (cmp.sh; run as BLOCK=160000 cmp.sh Q03=... Q05=... Q07=..., then BLOCK=180000 cmp.sh Q05=... G=...):
#   set -uo pipefail
#   cd /tmp/runtreeQ
#   export PYTHONPATH=/tmp/runtreeQ OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
#   . /work/main/.venv/bin/activate
#   BLOCK=${BLOCK:-160000}; SEEDS=${SEEDS:-10}
#   mkdir -p /work/runQ/cmp$BLOCK
#   for pair in "$@"; do
#     name=${pair%%=*}; ckpt=${pair#*=}
#     [ -f /work/runQ/cmp$BLOCK/$name/results.json ] && continue
#     stage-sumo eval --checkpoint $ckpt --out /work/runQ/cmp$BLOCK/$name --seeds $SEEDS --first-seed $BLOCK --imitation-episodes 0 \
#       --scenario left_turn,right_turn,straight,left_turn:random,right_turn:random,straight:random --workers 2 --torch-threads 1 \
#       --execute controls --aggressiveness 0.5 --no-progress > /work/runQ/cmp$BLOCK/$name.log 2>&1
#     echo "$name rc=$?"
#   done

# Step 3 (evalQ.sh CKPT OUT): the paper's protocol on the eval seeds
#   set -uo pipefail
#   cd /tmp/runtreeQ
#   export PYTHONPATH=/tmp/runtreeQ OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
#   . /work/main/.venv/bin/activate
#   start=$(date +%s)
#   stage-sumo eval --checkpoint $1 --out $2 --seeds 20 --imitation-episodes 0 \
#     --scenario left_turn,right_turn,straight,left_turn:random,right_turn:random,straight:random --workers 2 --torch-threads 1 \
#     --execute controls --aggressiveness 0.5 --no-progress
#   echo "rc=$? wall $(( $(date +%s) - start )) s"
