#!/usr/bin/env bash
# Twelfth session, after Q was bundled (not kept): a DAgger round of Q (R) and soups of G's fine-tunes (S1, S2).
# Step 1 (collect.sh):
#   set -euo pipefail
#   RUN=/work/runR
#   cd /tmp/runtreeR
#   export PYTHONPATH=/tmp/runtreeR OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
#   . /work/main/.venv/bin/activate
#   Q=/tmp/runtreeR/stage_sumo/models/stage_cpu.pt
#   start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
#   O="--workers 2 --no-progress --out $RUN/data"
#   stamp every
#   stage-sumo collect --driver policy --checkpoint $Q --expert mixed --scenario all,left_turn:random,right_turn:random,straight:random --episodes 40 --seed 41 $O
#   stamp turns
#   stage-sumo collect --driver policy --checkpoint $Q --expert mixed --scenario left_turn,right_turn:random --episodes 30 --seed 42 $O
#   stamp done

# Step 2 (runR.sh):
#   set -euo pipefail
#   RUN=/work/runR
#   cd /tmp/runtreeR
#   export PYTHONPATH=/tmp/runtreeR OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
#   . /work/main/.venv/bin/activate
#   Q=/tmp/runtreeR/stage_sumo/models/stage_cpu.pt
#   start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
#   stamp score
#   [ -f $RUN/pairs/pairs.parquet ] || stage-sumo score $RUN/data --pairs 100000 --out $RUN/pairs --seed 0
#   stamp train
#   [ -f $RUN/ckptR/last.pt ] || stage-sumo train $RUN/data --pairs $RUN/pairs/pairs.parquet --out $RUN/ckptR --config $RUN/train.yaml --seed 0 --max-steps 2000 --init-from $Q --no-progress
#   stamp interpolate
#   [ -f $RUN/QR05.pt ] || python -m training.interpolate $Q $RUN/ckptR/snapshots/step_002000.pt $RUN/data --pairs $RUN/pairs/pairs.parquet --alpha 0.5 --out $RUN/QR05.pt
#   stamp compare
#   BLOCK=160000 /work/runQ/cmp.sh R2000=$RUN/ckptR/snapshots/step_002000.pt QR05=$RUN/QR05.pt
#   stamp done

# Step 3 (soup.sh):
#   set -euo pipefail
#   RUN=/work/runR
#   cd /tmp/runtreeR
#   export PYTHONPATH=/tmp/runtreeR OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
#   . /work/main/.venv/bin/activate
#   G=/work/runR/G.pt   # G, bundled before Q: git show 32cf425:stage_sumo/models/stage_cpu.pt
#   start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
#   N=/work/runN/ckpt/snapshots/step_001000.pt
#   P=/work/runN/ckptP/snapshots/step_002000.pt
#   stamp S1
#   [ -f $RUN/S1.pt ] || python -m training.interpolate $N $P /work/runN/data --pairs /work/runN/pairs2/pairs.parquet --alpha 0.5 --out $RUN/S1.pt
#   stamp compare S1
#   BLOCK=160000 /work/runQ/cmp.sh S1=$RUN/S1.pt &
#   stamp S2
#   [ -f $RUN/S2.pt ] || python -m training.interpolate $RUN/G.pt $RUN/S1.pt /work/runN/data --pairs /work/runN/pairs2/pairs.parquet --alpha 0.6667 --out $RUN/S2.pt
#   wait
#   stamp compare S2
#   BLOCK=160000 /work/runQ/cmp.sh S2=$RUN/S2.pt
#   stamp done
