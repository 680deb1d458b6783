"""What a `--scenario` argument names, for every command: the one place scenario arguments are resolved.

An item is one of
- a scenario name under `networks/` (`left_turn`), a scenario folder, or its scenario.yaml;
- a directory of scenario folders (what `stage-sumo scenarios generate` writes): each map in it;
- `<family>:random`: a fresh map of the family for every episode, drawn from the episode seed
  (the family is a name under `networks/families/` or a family .yaml file);
- `<family>:<seed>`: one map of the family (the same as `scenarios generate --seed <seed>` writes);
- `all`: every scenario under `networks/`;
- the label a dataset or report gives a generated scenario (`left_turn_random`, `left_turn_s000123`).
Items can be joined by commas. Each is checked when it is resolved, so a typo is one line
before anything runs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

from stage_sumo.errors import UserError
from stage_sumo.sim.scenario import Scenario, list_scenarios, load_scenario

RANDOM = "random"
LABEL_RE = re.compile(rf"^(?P<family>[a-z_]+?)_(?:(?P<random>{RANDOM})|s(?P<seed>\d{{6,}}))$")
"""Labels of generated scenarios (`left_turn_random`, `left_turn_s000123`): they resolve back to their source."""

SCENARIO_HELP = ("left_turn, right_turn, straight, all (default), a scenario folder or scenario.yaml, a directory of "
                 "them (`stage-sumo scenarios generate`), or FAMILY:random (a fresh map per episode) / FAMILY:SEED; "
                 "comma-separated for several")
"""The --scenario help of every command (they all resolve it with `resolve_scenarios`)."""


@dataclass(frozen=True)
class ScenarioSource:
    """One resolved scenario item: where its scenario comes from, and the name results carry.

    spec: what to hand to another process to resolve it again (a name, an absolute folder or
        YAML path, or `<family>:random` / `<family>:<seed>` with an absolute family path if it
        is a file); `resolve_scenario(spec)` gives this source back.
    label: the scenario name in episode ids, manifests and reports: the scenario's own name, or
        `<family>_random` for maps drawn per episode.
    family: the family (name or absolute .yaml path) for generated maps, else None.
    map_seed: the one map of a `<family>:<seed>` item; None otherwise.
    """

    spec: str
    label: str
    family: str | None = None
    map_seed: int | None = None

    @property
    def per_episode(self) -> bool:
        """A fresh map for every episode seed."""
        return self.family is not None and self.map_seed is None

    def scenario(self, episode_seed: int | None = None) -> Scenario:
        """The scenario the episode with this seed drives (generated and built on first use)."""
        if self.family is None:
            return load_scenario(self.spec)
        from stage_sumo.scenarios.generate import cached_map

        if self.map_seed is not None:
            return cached_map(self.family, self.map_seed)
        if episode_seed is None:
            raise ValueError(f"{self.spec} draws its map from the episode seed; pass one")
        return cached_map(self.family, map_seed_of(episode_seed))

    def digest(self) -> str:
        """Digest of the definition (scenario files, or family file + generator version): edits change it."""
        if self.family is None:
            return scenario_digest(load_scenario(self.spec))
        from stage_sumo.scenarios.family import load_family
        from stage_sumo.scenarios.generators import GENERATOR_VERSION

        family = load_family(self.family)
        return hashlib.sha256(f"{family.sha256}:{GENERATOR_VERSION}:{self.map_seed}".encode()).hexdigest()[:16]


def map_seed_of(episode_seed: int) -> int:
    """The map an episode of `<family>:random` drives: the map seed is the episode seed itself, so a
    dataset's (scenario, seed) pairs name its maps, evaluation seeds unseen in training are unseen
    maps too, and `scenarios generate --seed S --count 1` writes the map of episode S."""
    return int(episode_seed)


def map_identity(label: str, seed: int) -> str:
    """The map an episode (scenario label, seed) drove: `<family>_random` episodes drove the map named
    `<family>_s<seed>`; every other scenario is its own map (a generated folder is named so too)."""
    if label.endswith(f"_{RANDOM}"):
        from stage_sumo.scenarios.generate import map_name

        return map_name(label[: -len(RANDOM) - 1], map_seed_of(seed))
    return label


def scenario_digest(scenario: Scenario) -> str:
    """Digest of a scenario's parameters and the content of its files (network, additional, routes)."""
    import json

    paths = ("folder", "yaml_path", "sources", "net_file", "additional_files", "route_files")  # where, not what: content below
    fields = {k: v for k, v in dataclasses.asdict(scenario).items() if k not in paths}
    digest = hashlib.sha256(json.dumps(fields, sort_keys=True, default=str).encode())
    for source in scenario.input_files:
        digest.update(Path(source).read_bytes())
    return digest.hexdigest()[:16]


def resolve_scenarios(arg: str) -> list[ScenarioSource]:
    """Every scenario a `--scenario` argument names (comma-separated items, see the module doc)."""
    sources: list[ScenarioSource] = []
    for item in [p.strip() for p in str(arg).split(",") if p.strip()]:
        if item == "all":
            sources += [ScenarioSource(name, name) for name in list_scenarios()]
        else:
            sources += _resolve_item(item)
    if not sources:
        raise UserError("--scenario is empty")
    labels = [s.label for s in sources]
    twice = sorted({x for x in labels if labels.count(x) > 1})
    if twice:
        raise UserError(f"--scenario names scenario '{twice[0]}' twice")
    return sources


def resolve_scenario(spec: str) -> ScenarioSource:
    """Exactly one scenario (a source's `spec`, or a user's single item)."""
    sources = resolve_scenarios(spec)
    if len(sources) != 1:
        raise UserError(f"'{spec}' names {len(sources)} scenarios; give one")
    return sources[0]


def _resolve_item(item: str) -> list[ScenarioSource]:
    family, sep, suffix = item.rpartition(":")
    if sep and family and (suffix == RANDOM or suffix.isdigit()):
        return [_family_source(family, suffix)]
    path = Path(item)
    if item in list_scenarios():
        return [ScenarioSource(item, load_scenario(item).name)]
    if path.is_dir() and not (path / "scenario.yaml").is_file():
        folders = sorted(p.parent for p in path.glob("*/scenario.yaml"))
        if not folders:
            raise UserError(f"--scenario '{item}': the directory holds no scenario.yaml, nor folders with one")
        return [ScenarioSource(str(f.resolve()), load_scenario(f).name) for f in folders]
    if path.exists():
        scenario = load_scenario(path)  # one-line error naming the file if it is not a scenario
        return [ScenarioSource(str(path.resolve()), scenario.name)]
    from stage_sumo.scenarios.family import family_names

    label = LABEL_RE.match(item)
    if label and label["family"] in family_names():  # a label from a dataset or report names its source
        return [_family_source(label["family"], RANDOM if label["random"] else str(int(label["seed"])))]

    known = ", ".join(list_scenarios())
    raise UserError(f"unknown scenario '{item}' (known: {known}; a scenario folder; or a family with a suffix: "
                    f"{', '.join(f + ':random' for f in family_names())})")


def _family_source(family: str, suffix: str) -> ScenarioSource:
    from stage_sumo.scenarios.family import family_path, load_family

    path = family_path(family)
    load_family(path)  # validate now: a bad range is one line before anything runs
    spec_family = family if path.suffix not in (".yaml", ".yml") or not Path(family).suffix else str(path.resolve())
    stem = Path(family).stem if Path(family).suffix else family
    if suffix == RANDOM:
        return ScenarioSource(f"{spec_family}:{RANDOM}", f"{stem}_{RANDOM}", family=spec_family)
    from stage_sumo.scenarios.generate import map_name

    seed = int(suffix)
    return ScenarioSource(f"{spec_family}:{seed}", map_name(stem, seed), family=spec_family, map_seed=seed)
