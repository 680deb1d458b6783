#!/usr/bin/env bash
# Reproduce the bundled default model (stage_sumo/models/stage_cpu.pt) end to end on a 2-core CPU:
#   1. collect clean mixed scripted episodes (all scenarios)
#   2. collect DART recovery episodes: the same drivers with noise on the executed controls
#   3. score (rule pairs) -> train (cpu preset, normalised controls) -> select best.pt in closed loop
#   4. DAgger rounds: the policy drives, a shadow expert labels -> aggregate -> score -> warm-started
#      train -> select. From round MAP_ROUND on, the data also grows on generated maps (a fresh map
#      of each family per episode seed: clean, DART and DAgger episodes), so the later rounds learn
#      roads beyond the three fixed ones once the policy drives those well
#   5. compare the rounds' best.pt on a wider validation set (5 styles, fixed + generated maps); then a
#      corrections round: the last round's data again, warm-started from the best round so far, with
#      DAgger corrections (rows where the policy was wrong by its expert) drawn CORRECTION_WEIGHT times
#      as often (StageConfig.correction_weight); compared with the others
#   6. hidden-motion rounds (StageConfig.hide_ego_motion, the copycat fix): the best round so far retrained
#      on the same data with the ego's own motion hidden from the policy, then HIDDEN_MOTION_ROUNDS - 1
#      DAgger rounds of that policy; compared with the others, and the best round is bundled
#   7. (FRESH=1, the default) fresh data with today's scripted drivers (short overtake patience, a shadow expert
#      that finishes a pull-out the policy has started): a warm start from the best round on it, one DAgger
#      round of that, the best of those and the best round kept (`fresh_data` below); then the same again
#      from that best with the history's range widened to 150 m (observation spec 4); then the junction stage
#      (`fresh_data ... junction` below): the same recipe from that best on observation spec 5 (the time to the priority
#      car as an input), with left-turn DAgger episodes and the decoder conditioned on each episode's style
#      (StageConfig.style_condition "episode", the default since 2026-12-24); then the give-way stage
#      (`give_way_stage` below): more DAgger episodes of the junction stage's best and a warm start with the
#      expert's give-way stops drawn more often (StageConfig.give_way_weight); then the robust fine-tune stage
#      (`robust_fine_tune_stage` below): two more DAgger rounds, a 3,000-step warm start from the give-way
#      stage's best on all of it, and the weights halfway between the two (training.interpolate), bundled
# Every stage resumes (collect skips finished episodes, train/select skip what is done), so an
# interrupted run is continued by running the same command again.
# Usage: scripts/train_bundled_model.sh [RUN_DIR]
# env: EPISODES (clean, per scenario), NOISY_EPISODES, DAGGER_EPISODES, DAGGER_ROUNDS, PAIRS,
#      MAX_STEPS, DAGGER_STEPS, SELECT_SEEDS, SELECT_CANDIDATES, WORKERS, BUNDLE (0: stop before bundling),
#      MAP_ROUND, MAP_EPISODES, MAP_NOISY_EPISODES, MAP_DAGGER_EPISODES (per family),
#      CORRECTION_WEIGHT (1: no corrections round), CORRECTION_THRESHOLD, HIDDEN_MOTION_ROUNDS (0: none),
#      FRESH (0: no fresh-data rounds)
# The bundled model is the robust fine-tune stage's interpolation (RUN/robust/ckpt) between the give-way stage's
# best (bundled before it) and the 2,000-step snapshot of a 3,000-step warm start from that best; the give-way
# stage is a 1,000-step warm start (RUN/giveway/ckpt) from the junction stage's
# round 2 at 2,000 steps (RUN/junction/ckpt2, bundled before it), built on the 150 m stage's
# round 2 (RUN/fresh150/ckpt2, bundled before it), built on fresh round 2 (RUN/fresh/ckpt2), built on the corrections round, round 5 (DAGGER_ROUNDS=4; its run named the folder ckpt5c),
# by FRESH=1; FRESH=0 stops at round 5 and bundles the best round.
# Rounds 0-5 of the bundled model's run were collected with the scripted drivers before the overtake changes
# (commits 0e0eda6, 66a012a: a 10-0.5 s patience, no lean adoption); a run today collects every stage with
# today's drivers, so its rounds will not match the recorded ones exactly. Wall time on this 2-core CPU: rounds
# 0-5 about 3 h 10 min (several sessions), the first fresh-data stage about 40 min (collection 12 + 4.5 min, training
# 9 + 7.5 min, selection 4 min), the 150 m stage 42 min (collection 16 + 5.3 min, training 8.6 + 7.3, selection 4.4),
# the junction stage 29 min (collection 12.6 + 3.9 min, training 5.2 + 4.8 min, selection 2 min), the give-way
# stage about 31 min (collection ~16 min over two sessions, training 8 min, selection 7 min), the robust fine-tune
# stage about 37 min (collection 5.3 + 4.7 min, training 6.3 + 15.4 min, interpolation 5 min).
# Every round before the junction stage was trained with the decoder conditioned on each sample's own style value
# (style_condition "sample", the only way then); a run today trains them with today's default, "episode".
# HIDDEN_MOTION_ROUNDS=2 adds rounds 6-7 (folders ckpt6m, ckpt7m in that run): compared, not better (88.9 / 82.2 %
# vs 89.6 % on the validation episodes; docs/results/issue11/README.md), so the default leaves them out.
set -euo pipefail
RUN=${1:-runs/bundled}
EPISODES=${EPISODES:-60}
NOISY_EPISODES=${NOISY_EPISODES:-40}
DAGGER_EPISODES=${DAGGER_EPISODES:-30}
DAGGER_ROUNDS=${DAGGER_ROUNDS:-4}
MAP_ROUND=${MAP_ROUND:-3}
MAP_EPISODES=${MAP_EPISODES:-20}
MAP_NOISY_EPISODES=${MAP_NOISY_EPISODES:-10}
MAP_DAGGER_EPISODES=${MAP_DAGGER_EPISODES:-10}
MAPS=left_turn:random,right_turn:random,straight:random
DART_NOISE="--noise 0.1 --noise-steer 0.06 --noise-correlation-s 0.5"  # every DART collection's executed-control noise
PAIRS=${PAIRS:-100000}
MAX_STEPS=${MAX_STEPS:-6000}
DAGGER_STEPS=${DAGGER_STEPS:-3000}
SELECT_SEEDS=${SELECT_SEEDS:-2}
SELECT_CANDIDATES=${SELECT_CANDIDATES:-4}
BUNDLE=${BUNDLE:-1}
CORRECTION_WEIGHT=${CORRECTION_WEIGHT:-3}
CORRECTION_THRESHOLD=${CORRECTION_THRESHOLD:-0.3}
HIDDEN_MOTION_ROUNDS=${HIDDEN_MOTION_ROUNDS:-0}
FRESH=${FRESH:-1}
WORKERS=${WORKERS:-2}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} MKL_NUM_THREADS=${MKL_NUM_THREADS:-1}
mkdir -p "$RUN"
start=$(date +%s)
stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }

# --seed 0 / 1 / 1+round (fixed maps) and 20 / 21 / 21+round (generated maps) are the bases of hashed
# episode seeds (0-999,999; a generated map's seed is its episode's); the checkpoint records its
# episode ids, and stage-sumo eval refuses any evaluation seed among them; selection uses validation
# seeds from 60000 on, skipping the dataset's and the evaluation's.
stamp "collect clean"
stage-sumo collect --driver mixed --scenario all --episodes "$EPISODES" --seed 0 --out "$RUN/data" \
    --workers "$WORKERS" --no-progress
stamp "collect DART recovery data"
stage-sumo collect --driver mixed --scenario all --episodes "$NOISY_EPISODES" --seed 1 --out "$RUN/data" \
    $DART_NOISE --workers "$WORKERS" --no-progress

train_round() {  # $1 = round, $2 = init checkpoint or "", $3 = config (default: the cpu preset)
    local round=$1 init=$2 config=${3:-cpu} steps=$MAX_STEPS
    local ckpt="$RUN/ckpt$round"
    if [ -f "$ckpt/selection.json" ]; then  # trained and selected in an earlier run; later rounds added data
        stamp "round $round: done before ($ckpt/selection.json), skipped"
        return
    fi
    if [ ! -f "$RUN/pairs$round/pairs.parquet" ]; then
        stamp "round $round: score"
        stage-sumo score "$RUN/data" --pairs "$PAIRS" --out "$RUN/pairs$round" --seed 0
    fi
    if [ -n "$init" ]; then steps=$DAGGER_STEPS; fi
    stamp "round $round: train"
    if [ -f "$ckpt/last.pt" ]; then  # interrupted (or finished: then nothing to do)
        stage-sumo train "$RUN/data" --pairs "$RUN/pairs$round/pairs.parquet" --out "$ckpt" --resume \
            --max-steps "$steps" --no-progress
    else
        stage-sumo train "$RUN/data" --pairs "$RUN/pairs$round/pairs.parquet" --out "$ckpt" --config "$config" --seed 0 \
            --max-steps "$steps" ${init:+--init-from "$init"} --no-progress
    fi
    stamp "round $round: closed-loop selection"
    stage-sumo select "$ckpt" --seeds "$SELECT_SEEDS" --styles=-1,0,1 --candidates "$SELECT_CANDIDATES" \
        --workers "$WORKERS" --no-progress
}

dagger_collect() {  # $1 = round, $2 = the policy that drives (the previous round's best.pt)
    local round=$1 previous=$2
    stamp "round $round: DAgger collect (policy drives, shadow expert labels)"
    stage-sumo collect --driver policy --checkpoint "$previous" --expert mixed --scenario all \
        --episodes "$DAGGER_EPISODES" --seed $((1 + round)) --out "$RUN/data" --workers "$WORKERS" --no-progress
    if [ "$round" -ge "$MAP_ROUND" ]; then
        if [ "$round" -eq "$MAP_ROUND" ]; then
            stamp "round $round: clean + DART episodes on generated maps"
            stage-sumo collect --driver mixed --scenario "$MAPS" --episodes "$MAP_EPISODES" --seed 20 \
                --out "$RUN/data" --workers "$WORKERS" --no-progress
            stage-sumo collect --driver mixed --scenario "$MAPS" --episodes "$MAP_NOISY_EPISODES" --seed 21 \
                --out "$RUN/data" $DART_NOISE --workers "$WORKERS" \
                --no-progress
        fi
        stamp "round $round: DAgger on generated maps"
        stage-sumo collect --driver policy --checkpoint "$previous" --expert mixed --scenario "$MAPS" \
            --episodes "$MAP_DAGGER_EPISODES" --seed $((21 + round)) --out "$RUN/data" --workers "$WORKERS" \
            --no-progress
    fi
}

train_round 0 ""
for round in $(seq 1 "$DAGGER_ROUNDS"); do
    previous="$RUN/ckpt$((round - 1))/best.pt"
    dagger_collect "$round" "$previous"
    train_round "$round" "$previous"
done
compare_rounds() {  # $1 = last round; sets BEST, the round whose best.pt drives best
    # Each round's best.pt was picked among its own snapshots on 18 validation episodes; the rounds are
    # compared on a wider validation set (every style of the sweep, the fixed maps and generated ones),
    # because one episode more or less is 5 points on 18 and the rounds differ by less. Earlier rounds'
    # episodes come from the selection cache.
    mkdir -p "$RUN/final/snapshots"
    for round in $(seq 0 "$1"); do
        cp "$RUN/ckpt$round/best.pt" "$RUN/final/snapshots/step_$(printf %06d "$round").pt"
    done
    stamp "final: rounds 0-$1 compared on the fixed and generated maps"
    stage-sumo select "$RUN/final" --seeds "$SELECT_SEEDS" --styles=-1,-0.5,0,0.5,1 \
        --scenario "left_turn,right_turn,straight,$MAPS" --workers "$WORKERS" --no-progress
    BEST=$(python -c 'import json, re, sys
report = json.load(open(sys.argv[1]))
print(int(re.search(r"step_(\d+)[.]pt$", report["best"]["checkpoint"]).group(1)))' "$RUN/final/selection.json")
}

fresh_data() {  # $1 = the model to start from, $2 = its folder under RUN, $3 = more flags for its first collect,
    # $4 = round 2's steps (1500), $5 = 1 for DAgger episodes on both left turns in each round (0)
    # Fresh data, a warm start on $1, one DAgger round, and the best of them selected into $RUN/$2/ckpt2/best.pt
    # Data collected with today's scripted drivers (the short overtake patience and the lean-adopting shadow
    # expert, docs/collect.md), which the rounds above were not: C's mix of clean, DART and generated-map
    # episodes, DAgger episodes of $1 (more on the straight roads, where the overtake was lost), a warm start
    # on all of it (2,000 steps, cosine), then a DAgger round of that model's last snapshot, warm-started from
    # it for $4 steps; the best of its snapshots, that model and $1 is kept (docs/results/issue11).
    local init=$1 F="$RUN/$2" O steps=${4:-1500} left_turns=${5:-0}
    O="--workers $WORKERS --no-progress --out $F/data"
    mkdir -p "$F"
    printf 'preset: cpu\ncorrection_weight: %s\ncorrection_threshold: %s\nlr_schedule: cosine\n' "$CORRECTION_WEIGHT" \
        "$CORRECTION_THRESHOLD" > "$F/train.yaml"
    stamp "$2: clean, DART, generated maps, DAgger of $init"
    stage-sumo collect --driver mixed --scenario all --episodes 80 --seed 0 $3 $O
    stage-sumo collect --driver mixed --scenario all --episodes 50 --seed 1 $DART_NOISE $O
    stage-sumo collect --driver mixed --scenario "$MAPS" --episodes 100 --seed 20 $O
    stage-sumo collect --driver mixed --scenario "$MAPS" --episodes 50 --seed 21 $DART_NOISE $O
    stage-sumo collect --driver policy --checkpoint "$init" --expert mixed --scenario all --episodes 40 --seed 6 $O
    stage-sumo collect --driver policy --checkpoint "$init" --expert mixed --scenario "$MAPS" --episodes 40 --seed 26 $O
    stage-sumo collect --driver policy --checkpoint "$init" --expert mixed --scenario straight,straight:random \
        --episodes 40 --seed 7 $O
    if [ "$left_turns" = 1 ]; then
        stage-sumo collect --driver policy --checkpoint "$init" --expert mixed --scenario left_turn,left_turn:random \
            --episodes 40 --seed 9 $O
    fi
    fresh_train "$F" 1 "$init" 2000
    local first="$F/ckpt1/snapshots/step_002000.pt"
    stamp "$2: DAgger round of $first"
    stage-sumo collect --driver policy --checkpoint "$first" --expert mixed --scenario all --episodes 40 --seed 8 $O
    stage-sumo collect --driver policy --checkpoint "$first" --expert mixed --scenario "$MAPS" --episodes 40 --seed 28 $O
    if [ "$left_turns" = 1 ]; then
        stage-sumo collect --driver policy --checkpoint "$first" --expert mixed --scenario left_turn,left_turn:random \
            --episodes 30 --seed 10 $O
    fi
    fresh_train "$F" 2 "$first" "$steps"
    cp "$init" "$F/ckpt2/snapshots/step_000000.pt"
    cp "$first" "$F/ckpt2/snapshots/step_000001.pt"
    stamp "$2: its snapshots, the warm start and the model it started from compared"
    stage-sumo select "$F/ckpt2" --seeds 3 --styles=-1,-0.5,0,0.5,1 --scenario "left_turn,right_turn,straight,$MAPS" \
        --workers "$WORKERS" --no-progress
}

# The junction stage: fresh_data on observation spec 5 (the collect default: no --observations-like; the first
# warm start widens the model's inputs, training/widening.py), with DAgger episodes on both left turns and a
# 2,000-step round 2; the decoder conditioned on the episode's style (style_condition "episode",
# training/README.md). The recorded run compared its start, round 1 and round 2 at 1,000 / 1,500 / 2,000 steps
# on 90 validation episodes, the close ones again on 180 (docs/results/issue11/README.md, eighth session); this
# also drives round 2's 500-step snapshot, on the 90.

give_way_stage() {  # $1 = the junction stage's folder
    # The give-way stage (2026-12-24, tenth session; docs/results/issue11/README.md, G): the junction stage's data,
    # its round-3 DAgger episodes (of round 2 at 1,000 steps: the recorded run's K3 data), then DAgger episodes of
    # the junction stage's best on the left turns (L), on all fixed scenarios, and on the right turns and straight
    # roads (M); a 1,000-step warm start from that best with the give-way stops drawn 5 times as often
    # (StageConfig.give_way_weight) beside L's correction weights; its snapshots and that best compared on a
    # fresh validation block (seeds 140000-140005), the winner bundled. The recorded run: 2,350 episodes,
    # 14 + 2 min of collection, 8 min of training (3.5 of them loading), 7 min of selection.
    local J=$1 F="$RUN/giveway" O init="$1/ckpt2/best.pt" k2_1000="$1/ckpt2/snapshots/step_001000.pt"
    O="--workers $WORKERS --no-progress --out $F/data"
    mkdir -p "$F"
    [ -d "$F/data" ] || cp -r "$J/data" "$F/data"
    stamp "give-way stage: DAgger episodes of $k2_1000 and $init"
    stage-sumo collect --driver policy --checkpoint "$k2_1000" --expert mixed --scenario all --episodes 40 --seed 11 $O
    stage-sumo collect --driver policy --checkpoint "$k2_1000" --expert mixed --scenario "$MAPS" --episodes 40 --seed 31 $O
    stage-sumo collect --driver policy --checkpoint "$k2_1000" --expert mixed --scenario left_turn,left_turn:random \
        --episodes 30 --seed 12 $O
    stage-sumo collect --driver policy --checkpoint "$init" --expert mixed --scenario left_turn,left_turn:random \
        --episodes 120 --seed 11 $O
    stage-sumo collect --driver policy --checkpoint "$init" --expert mixed --scenario all --episodes 60 --seed 12 $O
    stage-sumo collect --driver policy --checkpoint "$init" --expert mixed \
        --scenario right_turn,straight,right_turn:random,straight:random --episodes 40 --seed 13 $O
    [ -f "$F/pairs/pairs.parquet" ] || stage-sumo score "$F/data" --pairs "$PAIRS" --out "$F/pairs" --seed 0
    printf 'preset: cpu\ncorrection_weight: 3\ncorrection_threshold: 0.3\nbrake_correction_weight: 3\ngive_way_weight: 5\nlr_schedule: cosine\nnum_threads: 2\n' \
        > "$F/train.yaml"
    stamp "give-way stage: 1,000 steps from $init"
    [ -f "$F/ckpt/last.pt" ] || stage-sumo train "$F/data" --pairs "$F/pairs/pairs.parquet" --out "$F/ckpt" \
        --config "$F/train.yaml" --seed 0 --max-steps 1000 --init-from "$init" --no-progress
    cp "$init" "$F/ckpt/snapshots/step_000000.pt"
    stage-sumo select "$F/ckpt" --seeds 6 --first-seed 140000 --styles=-1,-0.5,0,0.5,1 \
        --scenario "left_turn,right_turn,straight,$MAPS" --workers "$WORKERS" --no-progress
}

robust_fine_tune_stage() {  # $1 = the give-way stage's folder; $2 = alpha
    # The robust fine-tune stage (2026-12-25, twelfth session; docs/results/issue11/README.md, Q): the give-way
    # stage's data and 290 DAgger episodes of its best (G; 200 on the straight roads, where G pulled out into
    # conflicts); a 1,000-step warm start from G on them (N); 240 DAgger episodes of N; a 3,000-step warm start
    # from G on all of it (P), whose 2,000-step snapshot drove more safely than G with a flatter knob on the
    # straight roads; the bundled model is the weights between the two, (1 - alpha) G + alpha P@2000
    # (`python -m training.interpolate`, WiSE-FT). The recorded run (over two sessions): collection 5.3 + 4.7 min,
    # training 6 + 15 min, the interpolation 5 min.
    local Gf=$1 alpha=$2 F="$RUN/robust" G="$1/ckpt/best.pt" O
    O="--workers $WORKERS --no-progress --out $F/data"
    mkdir -p "$F"
    [ -d "$F/data" ] || cp -r "$Gf/data" "$F/data"
    [ -f "$F/train.yaml" ] || cp "$Gf/train.yaml" "$F/train.yaml"
    stamp "robust fine-tune stage: DAgger episodes of $G"
    stage-sumo collect --driver policy --checkpoint "$G" --expert mixed --scenario straight,straight:random \
        --episodes 100 --seed 14 $O
    stage-sumo collect --driver policy --checkpoint "$G" --expert mixed \
        --scenario left_turn,left_turn:random,right_turn:random --episodes 30 --seed 15 $O
    [ -f "$F/pairs_n/pairs.parquet" ] || stage-sumo score "$F/data" --pairs "$PAIRS" --out "$F/pairs_n" --seed 0
    stamp "robust fine-tune stage: N, 1,000 steps from $G"
    [ -f "$F/ckpt_n/last.pt" ] || stage-sumo train "$F/data" --pairs "$F/pairs_n/pairs.parquet" --out "$F/ckpt_n" \
        --config "$F/train.yaml" --seed 0 --max-steps 1000 --init-from "$G" --no-progress
    stamp "robust fine-tune stage: DAgger episodes of N"
    stage-sumo collect --driver policy --checkpoint "$F/ckpt_n/snapshots/step_001000.pt" --expert mixed \
        --scenario "all,$MAPS" --episodes 40 --seed 16 $O
    [ -f "$F/pairs/pairs.parquet" ] || stage-sumo score "$F/data" --pairs "$PAIRS" --out "$F/pairs" --seed 0
    stamp "robust fine-tune stage: P, 3,000 steps from $G"
    [ -f "$F/ckpt_p/last.pt" ] || stage-sumo train "$F/data" --pairs "$F/pairs/pairs.parquet" --out "$F/ckpt_p" \
        --config "$F/train.yaml" --seed 0 --max-steps 3000 --init-from "$G" --no-progress
    stamp "robust fine-tune stage: (1 - $alpha) G + $alpha P@2000"
    mkdir -p "$F/ckpt"
    cp "$F/ckpt_p/metrics.jsonl" "$F/ckpt/metrics.jsonl"
    [ -f "$F/ckpt/best.pt" ] || python -m training.interpolate "$G" "$F/ckpt_p/snapshots/step_002000.pt" "$F/data" \
        --pairs "$F/pairs/pairs.parquet" --alpha "$alpha" --out "$F/ckpt/best.pt"
}

fresh_train() {  # $1 = the fresh stage's folder, $2 = its round, $3 = init checkpoint, $4 = steps
    local F=$1 ckpt="$1/ckpt$2"
    [ -f "$F/pairs$2/pairs.parquet" ] || stage-sumo score "$F/data" --pairs "$PAIRS" --out "$F/pairs$2" --seed 0
    stamp "$(basename "$F") round $2: train ($4 steps from $3)"
    if [ -f "$ckpt/last.pt" ]; then
        stage-sumo train "$F/data" --pairs "$F/pairs$2/pairs.parquet" --out "$ckpt" --resume --max-steps "$4" --no-progress
    else
        stage-sumo train "$F/data" --pairs "$F/pairs$2/pairs.parquet" --out "$ckpt" --config "$F/train.yaml" --seed 0 \
            --max-steps "$4" --init-from "$3" --no-progress
    fi
}

if [ "$BUNDLE" = 1 ]; then
    compare_rounds "$DAGGER_ROUNDS"
    last=$DAGGER_ROUNDS
    if [ "$CORRECTION_WEIGHT" != 1 ]; then
        last=$((last + 1))
        printf 'preset: cpu\ncorrection_weight: %s\ncorrection_threshold: %s\n' "$CORRECTION_WEIGHT" \
            "$CORRECTION_THRESHOLD" > "$RUN/corrections.yaml"
        stamp "round $last: corrections x$CORRECTION_WEIGHT, warm start from round $BEST"
        train_round "$last" "$RUN/ckpt$BEST/best.pt" "$RUN/corrections.yaml"
        compare_rounds "$last"
    fi
    if [ "$HIDDEN_MOTION_ROUNDS" -gt 0 ]; then
        # The copycat fix (StageConfig.hide_ego_motion): the first round retrains the best so far on the
        # same data with the ego's own motion hidden; each later one is a DAgger round of that policy.
        # --config is given every time: a warm start with another config would turn the hiding off.
        printf 'preset: cpu\ncorrection_weight: %s\ncorrection_threshold: %s\nhide_ego_motion: true\n' \
            "$CORRECTION_WEIGHT" "$CORRECTION_THRESHOLD" > "$RUN/hidden_motion.yaml"
        first=$((last + 1))
        last=$((last + HIDDEN_MOTION_ROUNDS))
        stamp "round $first: the ego's own motion hidden, warm start from round $BEST"
        train_round "$first" "$RUN/ckpt$BEST/best.pt" "$RUN/hidden_motion.yaml"
        for round in $(seq $((first + 1)) "$last"); do
            previous="$RUN/ckpt$((round - 1))/best.pt"
            dagger_collect "$round" "$previous"
            train_round "$round" "$previous" "$RUN/hidden_motion.yaml"
        done
        compare_rounds "$last"
    fi
    if [ "$FRESH" = 1 ]; then
        # Three fresh-data stages: the first from the best round (its history sees 100 m, as that round was
        # trained), the second from the first's best with the history's range widened to the 150 m that the
        # scripted drivers and the world see (observation spec 4); the junction stage from the second's best is
        # bundled.
        fresh_data "$RUN/ckpt$BEST/best.pt" fresh "--observations-like $RUN/ckpt$BEST/best.pt"
        fresh_data "$RUN/fresh/ckpt2/best.pt" fresh150 "--observations-like $RUN/fresh/ckpt2/best.pt --history-range-m 150"
        fresh_data "$RUN/fresh150/ckpt2/best.pt" junction "" 2000 1
        give_way_stage "$RUN/junction"
        robust_fine_tune_stage "$RUN/giveway" 0.5
        stamp "bundling the robust fine-tune stage"
        python "$(dirname "$0")/bundle_model.py" "$RUN/robust" "$RUN/robust/ckpt" "$RUN/robust/pairs"
    else
        stamp "bundling round $BEST"
        python "$(dirname "$0")/bundle_model.py" "$RUN" "$RUN/ckpt$BEST" "$RUN/pairs$BEST"
    fi
fi
stamp "done"
