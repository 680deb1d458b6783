"""Sub-commands owned by stage_sumo.

Each command lives in its own module under `stage_sumo/` with an
`add_parser(sub)` function that registers its argparse parser and sets `func`;
list the module here to expose it on the `stage-sumo` command line.
"""

from __future__ import annotations

import argparse
import importlib

COMMAND_MODULES = (
    "stage_sumo.demo",
    "stage_sumo.bench",
    "stage_sumo.drive",
    "stage_sumo.collect.cli",
    "stage_sumo.evaluation.cli",
    "stage_sumo.evaluation.select_cli",
    "stage_sumo.gail.cli",
    "stage_sumo.scenarios.cli",
)


def register(sub: argparse._SubParsersAction) -> None:
    """Add every stage_sumo sub-command to the `stage-sumo` parser."""
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
