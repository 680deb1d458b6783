#!/usr/bin/env bash
# Mutation testing of one core module with mutmut (outside CI: minutes to hours per module).
#
#   scripts/mutation_test.sh MODULE [PYTEST_ARGS...]
#   e.g. scripts/mutation_test.sh stage_sumo/sim/geometry.py
#        scripts/mutation_test.sh scoring/score.py -k "not slow"
#
# Needs the `mutation` extra:  pip install -c constraints.txt -e ".[mutation]"
# Copies the work tree (tracked + untracked, not ignored files) to a scratch folder, configures
# mutmut there to mutate MODULE only and to run the tests listed for it below (the fast,
# in-process tests that exercise it; mutmut links a mutant only to tests that called its
# function in the test process, so CLI-subprocess tests would not count anyway), then prints
# the killed-mutant score. Mutants named in scripts/mutation_equivalent.txt (equivalent ones,
# each with its reason) are left out of the score.
# Environment: MUTATION_WORKERS (default 2), MUTATION_KEEP=1 keeps the scratch folder,
# MUTATION_SAMPLE=N runs a seeded uniform sample of N mutants (MUTATION_SEED, default 0) and prints the
# score with its 95 % interval: a quick estimate for sim/world.py, whose ~900 mutants take ~40 min with 2 workers.
set -euo pipefail

module=${1:?usage: scripts/mutation_test.sh MODULE [PYTEST_ARGS...]}
shift
repo=$(cd "$(dirname "$0")/.." && pwd)

# The tests that claim each module's behaviour (fast ones; world/builder need real SUMO).
case "$module" in
  stage_sumo/sim/geometry.py)         tests=(tests/test_core_geometry.py) ;;
  scoring/score.py)                   tests=(tests/test_scoring_score.py tests/test_scoring_rule.py) ;;
  training/losses.py)                 tests=(tests/test_training_losses.py tests/test_training_model.py) ;;
  stage_sumo/collect/store.py)        tests=(tests/test_collect_store.py -k "not kill") ;;
  training/data.py)                   tests=(tests/test_training_data.py) ;;  # the model tests train: minutes per mutant
  stage_sumo/drivers/policy.py)       tests=(tests/test_drive_policy.py) ;;
  # world: its own tests, plus the signal, safety and as-they-come network tests that reach its red-light, wrong-way
  # and conflict endings, signal offsets and route/additional files
  stage_sumo/sim/world.py)            tests=(tests/test_core_world.py tests/test_core_junctions.py
                                             tests/test_signals.py::test_driving_through_red_ends_in_red_light_with_the_signal_and_time
                                             tests/test_signals.py::test_red_light_threshold_and_record_only_come_from_the_scenario_yaml
                                             tests/test_signals.py::test_signal_phase_offset_is_drawn_per_seed_and_the_same_for_the_same_seed
                                             tests/test_signals.py::test_observations_show_the_signal_state_and_the_distance_to_its_stop_line
                                             tests/test_safety.py::test_cutting_in_front_of_a_priority_car_is_a_conflict_without_a_collision
                                             tests/test_safety.py::test_steering_into_the_opposite_carriageway_is_wrong_way
                                             tests/test_safety.py::test_strict_completion_stops_at_the_conflict_lenient_does_not
                                             tests/test_networks_as_they_come.py::test_net_file_runs_as_it_is_with_its_signal_programs_lane_widths_and_types
                                             tests/test_networks_as_they_come.py::test_route_file_traffic_scales_with_the_drawn_density
                                             tests/test_networks_as_they_come.py::test_sumo_refusing_a_network_as_it_comes_names_every_file_it_was_given
                                             tests/test_signals.py::test_world_config_overrides_whether_a_red_light_ends_the_episode) ;;
  # builder: the equivalence test checks every array against the reference builder; its default-size left-turn and
  # straight cases suffice for a mutant (~5 s instead of ~45 s for all four networks and both sizes)
  stage_sumo/observations/builder.py) tests=(tests/test_core_observations.py tests/test_observation_equivalence.py
                                             -k "not other and not signal_cross and not (right_turn and default)") ;;
  *) echo "mutation_test.sh: no test list for '$module' (add one to this script)" >&2; exit 2 ;;
esac
[[ -f "$repo/$module" ]] || { echo "mutation_test.sh: $module does not exist" >&2; exit 2; }
command -v mutmut >/dev/null || { echo "mutation_test.sh: mutmut not installed (pip install -c constraints.txt -e '.[mutation]')" >&2; exit 2; }

work=$(mktemp -d "${TMPDIR:-/tmp}/stage-sumo-mutation.XXXXXX")
[[ "${MUTATION_KEEP:-0}" == 1 ]] || trap 'rm -rf "$work"' EXIT
(cd "$repo" && git ls-files -co --exclude-standard -z | xargs -0 cp --parents -t "$work")

toml_list() { local out="" x; for x in "$@"; do out+="\"$x\", "; done; echo "[${out%, }]"; }
cat >> "$work/pyproject.toml" <<TOML

[tool.mutmut]
source_paths = ["stage_sumo", "scoring", "training", "networks"]
only_mutate = ["$module"]
also_copy = ["tests", "networks", "stage_sumo/models", "scoring/default_rules.yaml"]
pytest_add_cli_args_test_selection = $(toml_list "${tests[@]}" "$@")
pytest_add_cli_args = ["-p", "no:cacheprovider", "-q"]
TOML

cd "$work"
# The scratch copy must be what the tests import, not the editable install or a PYTHONPATH.
unset PYTHONPATH
export SDL_VIDEODRIVER=dummy SDL_AUDIODRIVER=dummy OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
echo "mutation_test.sh: $module against ${tests[*]} (scratch: $work)"
if [[ -n "${MUTATION_SAMPLE:-}" ]]; then
    # Generate every mutant and the test map, run none: mutmut stops with "nothing matches" for a name
    # that matches no mutant, after generating them all; then sample, and run those.
    if mutmut run --max-children "${MUTATION_WORKERS:-2}" "__none__" > "$work/mutmut-run.log" 2>&1 \
        || ! grep -q "nothing matches" "$work/mutmut-run.log"; then
        tail -30 "$work/mutmut-run.log"; exit 1
    fi
    mutmut results --all true > "$work/mutmut-all.txt"
    python "$repo/scripts/mutation_score.py" --sample "$MUTATION_SAMPLE" "${MUTATION_SEED:-0}" "$work/mutmut-all.txt" \
        > "$work/sample.txt"
    mapfile -t sample < "$work/sample.txt"
    echo "mutation_test.sh: running ${#sample[@]} sampled mutants of $(wc -l < "$work/mutmut-all.txt")"
    mutmut run --max-children "${MUTATION_WORKERS:-2}" "${sample[@]}" >> "$work/mutmut-run.log" 2>&1 \
        || { tail -30 "$work/mutmut-run.log"; exit 1; }
    mutmut results --all true > "$work/mutmut-all.txt"
    python "$repo/scripts/mutation_score.py" --sampled "$work/sample.txt" "$work/mutmut-all.txt" \
        "$repo/scripts/mutation_equivalent.txt"
    echo "inspect a survivor: (cd $work && mutmut show NAME)   [with MUTATION_KEEP=1]"
    exit 0
fi
mutmut run --max-children "${MUTATION_WORKERS:-2}" > "$work/mutmut-run.log" 2>&1 || { tail -30 "$work/mutmut-run.log"; exit 1; }
mutmut export-cicd-stats > /dev/null
mutmut results > "$work/mutmut-results.txt"
python "$repo/scripts/mutation_score.py" "$work/mutants/mutmut-cicd-stats.json" "$work/mutmut-results.txt" \
    "$repo/scripts/mutation_equivalent.txt"
echo "inspect a survivor: (cd $work && mutmut show NAME)   [with MUTATION_KEEP=1]"
