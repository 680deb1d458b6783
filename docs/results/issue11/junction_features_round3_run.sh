#!/usr/bin/env bash
# Run J, round 3: a DAgger round of J2's last snapshot, warm-started from it for 1,500 steps, compared with F2 and J2.
set -euo pipefail
RUN=/work/runJ
cd /tmp/runtreeJ
export PYTHONPATH=/tmp/runtreeJ OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
INIT=/tmp/runtreeJ/stage_sumo/models/stage_cpu.pt
MAPS=left_turn:random,right_turn:random,straight:random
O="--workers 2 --no-progress --out $RUN/data"
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
SECOND=$RUN/ckpt2/snapshots/step_001500.pt
stamp dagger
stage-sumo collect --driver policy --checkpoint $SECOND --expert mixed --scenario all --episodes 40 --seed 11 $O
stage-sumo collect --driver policy --checkpoint $SECOND --expert mixed --scenario $MAPS --episodes 40 --seed 31 $O
stage-sumo collect --driver policy --checkpoint $SECOND --expert mixed --scenario left_turn,left_turn:random --episodes 30 --seed 12 $O
[ -f $RUN/pairs3/pairs.parquet ] || stage-sumo score $RUN/data --pairs 100000 --out $RUN/pairs3 --seed 0
stamp "train 3"
if [ ! -f $RUN/ckpt3/snapshots/step_001500.pt ]; then
  stage-sumo train $RUN/data --pairs $RUN/pairs3/pairs.parquet --out $RUN/ckpt3 --config $RUN/train.yaml --seed 0 --max-steps 1500 --init-from $SECOND --no-progress
fi
cp $INIT $RUN/ckpt3/snapshots/step_000000.pt
cp $SECOND $RUN/ckpt3/snapshots/step_000002.pt
stamp select
stage-sumo select $RUN/ckpt3 --seeds 3 --styles=-1,-0.5,0,0.5,1 --scenario left_turn,right_turn,straight,$MAPS --workers 2 --no-progress
stamp done
