"""Network families: the parameter ranges of `networks/families/<family>.yaml`, validated, and the draw of one map.

A family file names its generator (`family: left_turn`) and gives, for every parameter
the generator declares, a `range`, `integers` or `choices`. Each parameter is drawn from
its own random stream (seeded by the map seed, the family and the parameter's name), so narrowing one
range does not change what the others draw.
"""

from __future__ import annotations

import hashlib
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from networks import FAMILIES_DIR
from stage_sumo.errors import UserError
from stage_sumo.sim.scenario import _Reader


@dataclass(frozen=True)
class Real:
    """A real parameter: the family file's `range` must lie within [low, high] (the generator's hard limits)."""

    low: float
    high: float
    decimals: int = 2


@dataclass(frozen=True)
class Integer:
    low: int
    high: int


@dataclass(frozen=True)
class Choice:
    values: tuple


ParameterKind = Real | Integer | Choice


@dataclass(frozen=True)
class ParameterRange:
    """One parameter as a family file draws it: a real or integer interval, or a list of choices."""

    name: str
    kind: str
    """"range", "integers" or "choices"."""
    values: tuple

    def draw(self, family: str, seed: int, decimals: int = 2) -> Any:
        rng = np.random.default_rng([int(seed), zlib.crc32(f"{family}.{self.name}".encode())])
        if self.kind == "range":
            return round(float(rng.uniform(self.values[0], self.values[1])), decimals) + 0.0
        if self.kind == "integers":
            return int(rng.integers(self.values[0], self.values[1] + 1))
        return self.values[int(rng.integers(len(self.values)))]


@dataclass(frozen=True)
class Family:
    """A family file, checked against its generator's declared parameters."""

    name: str
    """The generator (left_turn, right_turn, straight)."""
    path: Path
    description: str
    parameters: tuple[ParameterRange, ...]
    traffic: dict
    """Passed into every map's scenario.yaml `traffic` section unchanged (e.g. density_range)."""
    sha256: str
    """Digest of the file's bytes: part of every generated map's cache key."""

    def draw(self, seed: int) -> dict[str, Any]:
        """The parameters of map `seed`, in the generator's declared order."""
        from stage_sumo.scenarios.generators import generator

        kinds = generator(self.name).PARAMETERS
        return {p.name: p.draw(self.name, seed, getattr(kinds[p.name], "decimals", 2)) for p in self.parameters}


def family_names() -> list[str]:
    from stage_sumo.scenarios.generators import GENERATORS

    return sorted(GENERATORS)


def family_path(name_or_path: str | Path) -> Path:
    """`left_turn` -> networks/families/left_turn.yaml; a path to a .yaml is taken as it is."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml"):
        if not path.is_file():
            raise UserError(f"family file '{path}' does not exist")
        return path
    candidate = FAMILIES_DIR / f"{name_or_path}.yaml"
    if not candidate.is_file():
        raise UserError(f"unknown family '{name_or_path}' (known: {', '.join(family_names())}; "
                        "or give a family .yaml file)")
    return candidate


def load_family(name_or_path: str | Path) -> Family:
    """Read and validate a family file: every error is one line naming the file and key."""
    from stage_sumo.scenarios.generators import GENERATORS, generator

    path = family_path(name_or_path)
    data = path.read_bytes()
    try:
        raw = yaml.safe_load(data)
    except yaml.YAMLError as err:
        raise UserError(f"{path}: not valid YAML ({str(err).strip().splitlines()[0]})") from None
    top = _Reader(raw, str(path))
    name = top.take("family", str)
    if name not in GENERATORS:
        raise UserError(f"{path}.family: unknown family '{name}' (known: {', '.join(sorted(GENERATORS))})")
    description = top.take("description", str, "")
    declared = generator(name).PARAMETERS
    given = _Reader(top.take("parameters", dict), f"{path}:parameters")
    ranges = []
    for pname, kind in declared.items():
        if pname not in given.data:
            raise UserError(f"{path}:parameters: missing key '{pname}' (the {name} generator needs "
                            f"{', '.join(declared)})")
        ranges.append(_parameter(given.take(pname, dict), kind, pname, f"{path}:parameters.{pname}"))
    given.finish()
    traffic = top.take("traffic", dict, {})
    top.finish()
    return Family(name=name, path=path, description=description, parameters=tuple(ranges), traffic=traffic,
                  sha256=hashlib.sha256(data).hexdigest()[:16])


def _parameter(spec: dict, kind: ParameterKind, name: str, where: str) -> ParameterRange:
    if len(spec) != 1:
        raise UserError(f"{where}: expected exactly one of range, integers, choices, got {sorted(spec) or 'none'}")
    (key, value), = spec.items()
    if isinstance(kind, Choice):
        if key != "choices":
            raise UserError(f"{where}: this parameter takes 'choices' (one or more of {list(kind.values)})")
        if not isinstance(value, list) or not value:
            raise UserError(f"{where}.choices: expected a non-empty list, got {value!r}")
        for v in value:
            if v not in kind.values:
                raise UserError(f"{where}.choices: {v!r} is not one of {list(kind.values)}")
        return ParameterRange(name, "choices", tuple(value))
    expected = "range" if isinstance(kind, Real) else "integers"
    if key != expected:
        raise UserError(f"{where}: this parameter takes '{expected}: [low, high]', got '{key}'")
    numbers_ok = isinstance(value, list) and len(value) == 2 and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    if not numbers_ok or (expected == "integers" and not all(isinstance(v, int) for v in value)):
        raise UserError(f"{where}.{key}: expected [low, high] of {'integers' if expected == 'integers' else 'numbers'}, "
                        f"got {value!r}")
    low, high = value
    if low > high:
        raise UserError(f"{where}.{key}: low {low} > high {high}")
    if low < kind.low or high > kind.high:
        raise UserError(f"{where}.{key}: [{low}, {high}] leaves the generator's limits [{kind.low}, {kind.high}]")
    return ParameterRange(name, key, (low, high) if expected == "integers" else (float(low), float(high)))
