#!/usr/bin/env bash
# Run J: the fresh-data recipe from the bundled model (F2, spec 4) onto observation spec 5 (junction features),
# the first warm start widened (training.widening); plus left-turn DAgger episodes.
set -euo pipefail
RUN=/work/runJ
cd /tmp/runtreeJ
export PYTHONPATH=/tmp/runtreeJ OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
INIT=/tmp/runtreeJ/stage_sumo/models/stage_cpu.pt
MAPS=left_turn:random,right_turn:random,straight:random
DART="--noise 0.1 --noise-steer 0.06 --noise-correlation-s 0.5"
O="--workers 2 --no-progress --out $RUN/data"
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
printf 'preset: cpu\ncorrection_weight: 3\ncorrection_threshold: 0.3\nlr_schedule: cosine\n' > $RUN/train.yaml
stamp collect
stage-sumo collect --driver mixed --scenario all --episodes 80 --seed 0 $O
stage-sumo collect --driver mixed --scenario all --episodes 50 --seed 1 $DART $O
stage-sumo collect --driver mixed --scenario $MAPS --episodes 100 --seed 20 $O
stage-sumo collect --driver mixed --scenario $MAPS --episodes 50 --seed 21 $DART $O
stage-sumo collect --driver policy --checkpoint $INIT --expert mixed --scenario all --episodes 40 --seed 6 $O
stage-sumo collect --driver policy --checkpoint $INIT --expert mixed --scenario $MAPS --episodes 40 --seed 26 $O
stage-sumo collect --driver policy --checkpoint $INIT --expert mixed --scenario straight,straight:random --episodes 40 --seed 7 $O
stage-sumo collect --driver policy --checkpoint $INIT --expert mixed --scenario left_turn,left_turn:random --episodes 40 --seed 9 $O
train() {  # round init steps
  local ckpt=$RUN/ckpt$1
  if [ -f $ckpt/snapshots/step_$(printf %06d $3).pt ]; then stamp "train $1: done before"; return; fi
  [ -f $RUN/pairs$1/pairs.parquet ] || stage-sumo score $RUN/data --pairs 100000 --out $RUN/pairs$1 --seed 0
  stamp "train $1"
  if [ -f $ckpt/last.pt ]; then
    stage-sumo train $RUN/data --pairs $RUN/pairs$1/pairs.parquet --out $ckpt --resume --max-steps $3 --no-progress
  else
    stage-sumo train $RUN/data --pairs $RUN/pairs$1/pairs.parquet --out $ckpt --config $RUN/train.yaml --seed 0 --max-steps $3 --init-from $2 --no-progress
  fi
}
train 1 $INIT 2000
FIRST=$RUN/ckpt1/snapshots/step_002000.pt
stamp dagger
stage-sumo collect --driver policy --checkpoint $FIRST --expert mixed --scenario all --episodes 40 --seed 8 $O
stage-sumo collect --driver policy --checkpoint $FIRST --expert mixed --scenario $MAPS --episodes 40 --seed 28 $O
stage-sumo collect --driver policy --checkpoint $FIRST --expert mixed --scenario left_turn,left_turn:random --episodes 30 --seed 10 $O
train 2 $FIRST 1500
mkdir -p $RUN/ckpt2/snapshots
cp $INIT $RUN/ckpt2/snapshots/step_000000.pt
cp $FIRST $RUN/ckpt2/snapshots/step_000001.pt
stamp select
stage-sumo select $RUN/ckpt2 --seeds 3 --styles=-1,-0.5,0,0.5,1 --scenario left_turn,right_turn,straight,$MAPS --workers 2 --no-progress
stamp done
