#!/usr/bin/env bash
# Run K (2026-12-24), as it ran: five scripts one after the other (collect, round 1, round 2, its selection,
# round 3 and its selection; the 180-episode selection was one `stage-sumo select --seeds 6` over copies of the candidates).
# Today scripts/train_bundled_model.sh (junction_stage) runs the same commands.

# ---- collect.sh
set -euo pipefail
RUN=/work/runK
cd /tmp/runtreeK
export PYTHONPATH=/tmp/runtreeK OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
INIT=/tmp/runtreeK/stage_sumo/models/stage_cpu.pt
MAPS=left_turn:random,right_turn:random,straight:random
DART="--noise 0.1 --noise-steer 0.06 --noise-correlation-s 0.5"
O="--workers 2 --no-progress --out $RUN/data"
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
stamp collect
stage-sumo collect --driver mixed --scenario all --episodes 80 --seed 0 $O
stage-sumo collect --driver mixed --scenario all --episodes 50 --seed 1 $DART $O
stage-sumo collect --driver mixed --scenario $MAPS --episodes 100 --seed 20 $O
stage-sumo collect --driver mixed --scenario $MAPS --episodes 50 --seed 21 $DART $O
stage-sumo collect --driver policy --checkpoint $INIT --expert mixed --scenario all --episodes 40 --seed 6 $O
stage-sumo collect --driver policy --checkpoint $INIT --expert mixed --scenario $MAPS --episodes 40 --seed 26 $O
stage-sumo collect --driver policy --checkpoint $INIT --expert mixed --scenario straight,straight:random --episodes 40 --seed 7 $O
stage-sumo collect --driver policy --checkpoint $INIT --expert mixed --scenario left_turn,left_turn:random --episodes 40 --seed 9 $O
stamp done

# ---- train.sh
# Run K: the fresh-data recipe on spec 5 with the decoder conditioned on the episode's style (style_condition episode)
set -euo pipefail
RUN=/work/runK
while pgrep -f runK/collect.sh >/dev/null; do sleep 10; done
cd /tmp/runtreeK2
export PYTHONPATH=/tmp/runtreeK2 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
INIT=/tmp/runtreeK2/stage_sumo/models/stage_cpu.pt
MAPS=left_turn:random,right_turn:random,straight:random
O="--workers 2 --no-progress --out $RUN/data"
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
printf 'preset: cpu\ncorrection_weight: 3\ncorrection_threshold: 0.3\nlr_schedule: cosine\nnum_threads: 2\n' > $RUN/train.yaml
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
stamp done1

# ---- round2.sh
set -euo pipefail
RUN=/work/runK
cd /tmp/runtreeK2
export PYTHONPATH=/tmp/runtreeK2 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
MAPS=left_turn:random,right_turn:random,straight:random
O="--workers 2 --no-progress --out $RUN/data"
FIRST=$RUN/ckpt1/snapshots/step_002000.pt
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
stamp dagger
stage-sumo collect --driver policy --checkpoint $FIRST --expert mixed --scenario all --episodes 40 --seed 8 $O
stage-sumo collect --driver policy --checkpoint $FIRST --expert mixed --scenario $MAPS --episodes 40 --seed 28 $O
stage-sumo collect --driver policy --checkpoint $FIRST --expert mixed --scenario left_turn,left_turn:random --episodes 30 --seed 10 $O
stamp score
stage-sumo score $RUN/data --pairs 100000 --out $RUN/pairs2 --seed 0
stamp "train 2"
stage-sumo train $RUN/data --pairs $RUN/pairs2/pairs.parquet --out $RUN/ckpt2 --config $RUN/train.yaml --seed 0 --max-steps 2000 --init-from $FIRST --no-progress
stamp done

# ---- select.sh
set -euo pipefail
RUN=/work/runK
cd /tmp/runtreeK2
export PYTHONPATH=/tmp/runtreeK2 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
MAPS=left_turn:random,right_turn:random,straight:random
while pgrep -f runK/round2.sh >/dev/null; do sleep 10; done
S=$RUN/select2/snapshots; mkdir -p $S
cp /tmp/runtreeK2/stage_sumo/models/stage_cpu.pt $S/step_000000.pt
cp $RUN/ckpt1/snapshots/step_002000.pt $S/step_000001.pt
for s in 001000 001500 002000; do cp $RUN/ckpt2/snapshots/step_$s.pt $S/step_1$s.pt; done
start=$(date +%s)
stage-sumo select $RUN/select2 --seeds 3 --styles=-1,-0.5,0,0.5,1 --scenario left_turn,right_turn,straight,$MAPS --workers 2 --no-progress
echo "[$(( $(date +%s) - start )) s] select done"

# ---- round3.sh
set -euo pipefail
RUN=/work/runK
cd /tmp/runtreeK2
export PYTHONPATH=/tmp/runtreeK2 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
MAPS=left_turn:random,right_turn:random,straight:random
O="--workers 2 --no-progress --out $RUN/data"
FIRST=$RUN/select2/snapshots/step_1001000.pt
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
stamp dagger
stage-sumo collect --driver policy --checkpoint $FIRST --expert mixed --scenario all --episodes 40 --seed 11 $O
stage-sumo collect --driver policy --checkpoint $FIRST --expert mixed --scenario $MAPS --episodes 40 --seed 31 $O
stage-sumo collect --driver policy --checkpoint $FIRST --expert mixed --scenario left_turn,left_turn:random --episodes 30 --seed 12 $O
stamp score
stage-sumo score $RUN/data --pairs 100000 --out $RUN/pairs3 --seed 0
stamp "train 2"
stage-sumo train $RUN/data --pairs $RUN/pairs3/pairs.parquet --out $RUN/ckpt3 --config $RUN/train.yaml --seed 0 --max-steps 2000 --init-from $FIRST --no-progress
stamp done

# ---- select3.sh
set -euo pipefail
RUN=/work/runK
cd /tmp/runtreeK2
export PYTHONPATH=/tmp/runtreeK2 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
MAPS=left_turn:random,right_turn:random,straight:random
while pgrep -f runK/round3.sh >/dev/null; do sleep 10; done
S=$RUN/select3/snapshots; mkdir -p $S
cp $RUN/select2/snapshots/step_1001000.pt $S/step_000000.pt
for s in 000500 001000 001500 002000; do cp $RUN/ckpt3/snapshots/step_$s.pt $S/step_1$s.pt; done
start=$(date +%s)
stage-sumo select $RUN/select3 --seeds 3 --styles=-1,-0.5,0,0.5,1 --scenario left_turn,right_turn,straight,$MAPS --workers 2 --no-progress
echo "[$(( $(date +%s) - start )) s] select done"
