# Eleventh session, run N: DAgger episodes of G (the bundled model) -> 1,000-step warm start -> selection on block 150000.
# Step 1 (collect.sh):
set -euo pipefail
RUN=/work/runN
cd /tmp/runtreeN
export PYTHONPATH=/tmp/runtreeN OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
G=/tmp/runtreeN/stage_sumo/models/stage_cpu.pt
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
O="--workers 2 --no-progress --out $RUN/data"
stamp straight
stage-sumo collect --driver policy --checkpoint $G --expert mixed --scenario straight,straight:random --episodes 100 --seed 14 $O
stamp turns
stage-sumo collect --driver policy --checkpoint $G --expert mixed --scenario left_turn,left_turn:random,right_turn:random --episodes 30 --seed 15 $O
stamp done

# Step 2 (runN.sh):
set -euo pipefail
RUN=/work/runN
cd /tmp/runtreeN
export PYTHONPATH=/tmp/runtreeN OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
G=/tmp/runtreeN/stage_sumo/models/stage_cpu.pt
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
stamp score
[ -f $RUN/pairs/pairs.parquet ] || stage-sumo score $RUN/data --pairs 100000 --out $RUN/pairs --seed 0
stamp train
[ -f $RUN/ckpt/last.pt ] || stage-sumo train $RUN/data --pairs $RUN/pairs/pairs.parquet --out $RUN/ckpt --config $RUN/train.yaml --seed 0 --max-steps 1000 --init-from $G --no-progress
stamp select
cp $G $RUN/ckpt/snapshots/step_000000.pt
stage-sumo select $RUN/ckpt --seeds 6 --first-seed 150000 --styles=-1,-0.5,0,0.5,1 --scenario left_turn,right_turn,straight,left_turn:random,right_turn:random,straight:random --workers 2 --no-progress
stamp done

# train.yaml:
#   preset: cpu
#   correction_weight: 3
#   correction_threshold: 0.3
#   brake_correction_weight: 3
#   give_way_weight: 5
#   lr_schedule: cosine
#   num_threads: 2

# Then the DAgger round of N (N2, runN2.sh; not kept):
#   stage-sumo collect --driver policy --checkpoint $N --expert mixed --scenario all,left_turn:random,right_turn:random,straight:random --episodes 40 --seed 16 --workers 2 --no-progress --out $RUN/data
#   stamp score
#   [ -f $RUN/pairs2/pairs.parquet ] || stage-sumo score $RUN/data --pairs 100000 --out $RUN/pairs2 --seed 0
#   stamp train
#   [ -f $RUN/ckpt2/last.pt ] || stage-sumo train $RUN/data --pairs $RUN/pairs2/pairs.parquet --out $RUN/ckpt2 --config $RUN/train.yaml --seed 0 --max-steps 1000 --init-from $N --no-progress
#   stamp select
#   cp $N $RUN/ckpt2/snapshots/step_000000.pt
#   stage-sumo select $RUN/ckpt2 --seeds 6 --first-seed 170000 --styles=-1,-0.5,0,0.5,1 --scenario left_turn,right_turn,straight,left_turn:random,right_turn:random,straight:random --workers 2 --no-progress
#   stamp done
