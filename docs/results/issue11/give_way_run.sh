#!/usr/bin/env bash
# Run G (tenth session): M's data and pairs, warm start from the bundled model, L's weights plus give_way_weight 5
# (the give-way stops: expert brakes, area 0-8 m ahead, priority car < 3 s), 1,000 steps; selection on a fresh
# block (140000-140005), then the 130000 block of the bundled/L/M comparison.
set -euo pipefail
RUN=/work/runL
cd /tmp/runtreeG
export PYTHONPATH=/tmp/runtreeG OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
INIT=/tmp/runtreeG/stage_sumo/models/stage_cpu.pt
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
stamp train
stage-sumo train $RUN/data --pairs $RUN/pairsM/pairs.parquet --out $RUN/ckptG --config $RUN/trainG.yaml --seed 0 --max-steps 1000 --init-from $INIT --no-progress
stamp select
cp $INIT $RUN/ckptG/snapshots/step_000000.pt
stage-sumo select $RUN/ckptG --seeds 6 --first-seed 140000 --styles=-1,-0.5,0,0.5,1 --scenario left_turn,right_turn,straight,left_turn:random,right_turn:random,straight:random --workers 2 --no-progress
stamp done
#!/usr/bin/env bash
# Run M, retried (tenth session) now that the BEV is held packed: L's data + 160 DAgger episodes on right turns
# and straight roads (already collected, seed 13), pairs scored on all 2,350; same warm start/weights/steps as L.
set -euo pipefail
RUN=/work/runL
cd /tmp/runtreeL
export PYTHONPATH=/tmp/runtreeL OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SDL_VIDEODRIVER=dummy
. /work/main/.venv/bin/activate
INIT=/tmp/runtreeL/stage_sumo/models/stage_cpu.pt
start=$(date +%s); stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
stamp train
stage-sumo train $RUN/data --pairs $RUN/pairsM/pairs.parquet --out $RUN/ckptM --config $RUN/train.yaml --seed 0 --max-steps 1000 --init-from $INIT --no-progress
stamp select
cp $INIT $RUN/ckptM/snapshots/step_000000.pt
stage-sumo select $RUN/ckptM --seeds 6 --styles=-1,-0.5,0,0.5,1 --scenario left_turn,right_turn,straight,left_turn:random,right_turn:random,straight:random --workers 2 --no-progress
stamp done
