"""The registry of network-family generators and what every generator returns.

A generator module declares `PARAMETERS` (name -> `Real`/`Integer`/`Choice` with hard
limits, in drawing order) and `build(parameters, name, traffic) -> MapSources`, a pure
function of its arguments: the same parameters give byte-identical sources.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType

from stage_sumo.errors import UserError

GENERATORS = {name: f"stage_sumo.scenarios.{name}" for name in ("left_turn", "right_turn", "straight")}
"""Family name -> generator module."""

GENERATOR_VERSION = 1
"""Bump when a generator's output changes for the same parameters (it is part of every map's cache key)."""


@dataclass(frozen=True)
class MapSources:
    """One generated map: SUMO plain-XML files (name -> text) and the scenario.yaml mapping that uses them."""

    files: dict[str, str]
    scenario: dict


def generator(name: str) -> ModuleType:
    if name not in GENERATORS:
        raise UserError(f"unknown family '{name}' (known: {', '.join(sorted(GENERATORS))})")
    return importlib.import_module(GENERATORS[name])
