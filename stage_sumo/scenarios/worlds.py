"""The World for each episode, for any command that drives many episodes in one process.

libsumo runs one SUMO per process, so one World is open at a time; the last few stay
loaded (closed, road map kept) so that alternating between scenarios, or the styles of one
seed on a per-episode map, does not rebuild them. A per-episode family source gets the map of
the episode's seed; the others always get their one scenario.
"""

from __future__ import annotations

from collections import OrderedDict

from stage_sumo.scenarios.resolve import ScenarioSource, map_seed_of, resolve_scenario

KEEP_WORLDS = 4
"""Loaded worlds kept per process (a road map with its rasters is a few MB)."""


class EpisodeWorlds:
    """`get(source, seed)` -> the World to reset with `seed`; `close()` at the end."""

    def __init__(self, config=None, gui: bool = False, keep: int = KEEP_WORLDS):
        self.config = config
        self.gui = gui
        self.keep = keep
        self._worlds: OrderedDict[tuple, object] = OrderedDict()
        self._active = None

    def get(self, source: ScenarioSource | str, seed: int):
        from stage_sumo.sim.world import World

        if isinstance(source, str):
            source = resolve_scenario(source)
        # A world loaded for this source (and, per episode, this map) is the one: found without reading
        # its scenario.yaml again (that read cost more than a reset's SUMO load on the fixed maps).
        key = (source.spec, map_seed_of(seed) if source.per_episode else None)
        world = self._worlds.pop(key, None)
        if self._active is not None and self._active is not world:
            self._active.close()
        if world is None:
            world = World(source.scenario(seed), config=self.config, gui=self.gui)
        self._worlds[key] = world
        while len(self._worlds) > self.keep:
            _, old = self._worlds.popitem(last=False)
            old.close()
        self._active = world
        return world

    def close(self) -> None:
        for world in self._worlds.values():
            world.close()
        self._worlds.clear()
        self._active = None
