"""The mutation audit of issue 18, re-run: each listed breakage applied by hand to a scratch copy of the work
tree, the test that claims the behaviour run against it; every line must say KILLED.

    python scripts/check_listed_mutations.py [WORDS...]     (only the mutations whose name contains a word)

The breakages are the ones a user would feel (the knob disconnected, an empty BEV, a missed crossing collision,
workers ignoring --aggressiveness, ...); `scripts/mutation_test.sh` scores whole modules, this keeps the named
ones named. A mutation whose code moved fails loudly (its text is not found) instead of passing silently.
"""
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

SRC = pathlib.Path(__file__).resolve().parent.parent
MUTATIONS = [
 ("keepRoute=3 -> 2 (route not kept after moveToXY)", "stage_sumo/sim/world.py",
  "heading_to_sumo_angle(ego.heading), 3)", "heading_to_sumo_angle(ego.heading), 2)",
  ["tests/test_core_junctions.py::test_priority_traffic_yields_to_an_ego_inside_the_right_turn",
   "tests/test_core_junctions.py::test_sumo_keeps_the_ego_on_its_scenario_route_through_the_junction"]),
 ("collision candidates skip headings > 30 deg off", "stage_sumo/sim/world.py",
  "near = np.flatnonzero(dist < (self.params.length_m + traffic.length) / 2 + 3.0)",
  "near = np.flatnonzero((dist < (self.params.length_m + traffic.length) / 2 + 3.0) & (np.cos(traffic.heading - ego.heading) > math.cos(math.radians(30.0))))",
  ["tests/test_core_junctions.py::test_a_vehicle_crossing_the_ego_path_is_a_collision",
   "tests/test_core_junctions.py::test_an_oncoming_vehicle_in_the_ego_lane_is_a_collision"]),
 ("pair labels read flipped (1 - label)", "training/data.py",
  'label = frame["label"].to_numpy(dtype=np.float64)', 'label = 1.0 - frame["label"].to_numpy(dtype=np.float64)',
  ["tests/test_training_data.py"]),
 ("workers drop --aggressiveness", "stage_sumo/collect/runner.py",
  "    _WORKER = EpisodeCollector(config)", "    import dataclasses; _WORKER = EpisodeCollector(dataclasses.replace(config, aggressiveness=None))",
  ["tests/test_collect_resume.py::test_workers_drive_the_preset_and_aggressiveness_asked_for"]),
 ("the policy driver always sends style 0", "stage_sumo/drivers/policy.py",
  "out = self.policy.act(obs, self.style)", "out = self.policy.act(obs, 0.0)",
  ["tests/test_drive_policy.py"]),
 ("BEV vehicles channel always zero", "stage_sumo/observations/builder.py",
  "out[_VEHICLES] = self._vehicle_layer(s.traffic, ego)", "out[_VEHICLES] = 0",
  ["tests/test_core_observations.py"]),
 ("--execute trajectory ignored", "stage_sumo/drivers/policy.py",
  'if self.execute == "controls":', "if True:", ["tests/test_drive_policy.py"]),
 ("each DDP rank trains on the whole global batch", "training/data.py",
  "shard = slice(self.rank, None, self.world_size)", "shard = slice(None)",
  ["tests/test_training_data.py", "tests/test_training_ddp.py"]),
 ("non-atomic episode writes", "stage_sumo/collect/store.py",
  "atomic_write(out / relative_file, lambda tmp: tmp.write_bytes(data))", "(out / relative_file).write_bytes(data)",
  ["tests/test_collect_store.py"]),
 ("orphaned complete files no longer adopted", "stage_sumo/collect/store.py",
  "            self._adopt_orphans()", "            pass",
  ["tests/test_collect_store.py"]),
 ("a two-line unknown-scenario error", "stage_sumo/scenarios/resolve.py",
  "raise UserError(f\"unknown scenario '{item}' (known: {known}; a scenario folder; or a family with a suffix: \"",
  "raise UserError(f\"unknown scenario '{item}'\\n(known: {known}; a scenario folder; or a family with a suffix: \"",
  ["tests/test_drive.py::test_unknown_scenario_is_one_line"]),
 ("demo --driver X always builds the lane keeper", "stage_sumo/demo.py",
  "driver = make_driver(DriverSpec(check_driver_name(args.driver, DEMO_DRIVERS)))",
  "check_driver_name(args.driver, DEMO_DRIVERS); driver = make_driver(DriverSpec(LANE_KEEPING_DRIVER))",
  ["tests/test_core_bad_input.py::test_demo_drives_the_driver_it_is_asked_for"]),
]


def main(only: list[str]) -> int:
    work = pathlib.Path(tempfile.mkdtemp(prefix="stage-sumo-listed-mutations."))
    try:
        listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=SRC, capture_output=True,
                                text=True, check=True).stdout.split()
        for f in listed:
            (work / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(SRC / f, work / f)
        env = dict(os.environ, PYTHONPATH=str(work), SDL_VIDEODRIVER="dummy", OMP_NUM_THREADS="1")
        survivors = 0
        for name, path, old, new, tests in MUTATIONS:
            if only and not any(word in name for word in only):
                continue
            p = work / path
            text = p.read_text()
            if text.count(old) != 1:
                print(f"check_listed_mutations.py: {path}: the code of '{name}' moved ({text.count(old)} matches); "
                      "update the list", file=sys.stderr)
                return 2
            p.write_text(text.replace(old, new))
            r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests], cwd=work,
                               env=env, capture_output=True, text=True)
            p.write_text(text)
            failed = [line[7:] for line in r.stdout.splitlines() if line.startswith("FAILED")]
            verdict = "KILLED  " if r.returncode == 1 else "SURVIVED" if r.returncode == 0 else f"rc={r.returncode}"
            survivors += r.returncode != 1
            print(f"{verdict}  {name}: {failed[0] if failed else r.stdout.strip().splitlines()[-1]}", flush=True)
        return 1 if survivors else 0
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
