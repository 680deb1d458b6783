#!/usr/bin/env bash
# Run J, longer: J2 warm-started again on all of J's data (J3's pairs) for 2,500 steps; compared with F2 and J2.
set -euo pipefail
RUN=/work/runJ
cd /tmp/runtreeJ
export PYTHONPATH=/tmp/runtreeJ OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
INIT=/tmp/runtreeJ/stage_sumo/models/stage_cpu.pt
MAPS=left_turn:random,right_turn:random,straight:random
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
SECOND=$RUN/ckpt2/snapshots/step_001500.pt
stamp "train long"
if [ ! -f $RUN/ckptL/snapshots/step_002500.pt ]; then
  stage-sumo train $RUN/data --pairs $RUN/pairs3/pairs.parquet --out $RUN/ckptL --config $RUN/train.yaml --seed 0 --max-steps 2500 --init-from $SECOND --no-progress
fi
cp $INIT $RUN/ckptL/snapshots/step_000000.pt
cp $SECOND $RUN/ckptL/snapshots/step_000002.pt
rm -f $RUN/ckptL/snapshots/step_000500.pt $RUN/ckptL/snapshots/step_001000.pt
stamp select
stage-sumo select $RUN/ckptL --seeds 3 --styles=-1,-0.5,0,0.5,1 --scenario left_turn,right_turn,straight,$MAPS --workers 2 --no-progress
stamp done
