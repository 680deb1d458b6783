"""Scenario data: one folder per scenario with SUMO sources and scenario.yaml, and network families.

Only data lives here; the code that reads it is `stage_sumo.sim.scenario` (scenarios) and
`stage_sumo.scenarios` (families: generate, build, discover, validate).
"""

from pathlib import Path

NETWORKS_DIR = Path(__file__).resolve().parent
FAMILIES_DIR = NETWORKS_DIR / "families"
"""One `<family>.yaml` per procedural network family (parameter ranges)."""
