"""Scenarios as every command sees them: resolve `--scenario`, generate maps of network families, check them.

- `resolve`: the one function that turns a `--scenario` argument into scenario sources
  (names, folders, directories of folders, `<family>:random`, `<family>:<seed>`);
- `family`, `generators`, `left_turn` / `right_turn` / `straight`: network families
  (parameter ranges in `networks/families/*.yaml`) and the generator of each;
- `generate`: a family and a seed -> scenario folder -> built network (cached);
- `check`: the geometry check of a generated map; `show`: thumbnail grids;
- `worlds`: the World of each episode (one SUMO per process);
- `cli`: `stage-sumo scenarios generate | show | check`.
Parsing a scenario.yaml stays in `stage_sumo.sim.scenario`, building a network in `sim.netbuild`.
"""

from stage_sumo.scenarios.resolve import ScenarioSource, map_seed_of, resolve_scenario, resolve_scenarios
from stage_sumo.scenarios.worlds import EpisodeWorlds

__all__ = ["EpisodeWorlds", "ScenarioSource", "map_seed_of", "resolve_scenario", "resolve_scenarios"]
