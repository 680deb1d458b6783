"""A scenario's `.net.xml`: its own ready network as it is, or built from plain-XML sources with netconvert, cached.

A `network.net_file` is handed to SUMO untouched (no plain round trip, which would lose
signal programs, lane widths and road types). Plain sources are built on first use into a
cache keyed by a hash of the sources, the options and the SUMO version, so editing a source
rebuilds it and no test depends on a hand step; a failed build leaves nothing in the cache.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
from pathlib import Path

from stage_sumo.errors import UserError
from stage_sumo.files import atomic_write
from stage_sumo.sim.scenario import Scenario
from stage_sumo.sim.sumo_home import sumo_binary, sumo_home

LANE_WIDTH_M = 3.5
"""Default lane width (as MetaDrive's 3.5 m lanes)."""

BASE_OPTIONS = (
    "--no-turnarounds", "true",
    "--default.lanewidth", str(LANE_WIDTH_M),
    "--junctions.corner-detail", "8",
    # Keep the sources' coordinates: scenario positions are written in them.
    "--offset.disable-normalization", "true",
    "--no-warnings", "true",
)

_FLAG_FOR_SUFFIX = {
    ".nod.xml": "--node-files",
    ".edg.xml": "--edge-files",
    ".con.xml": "--connection-files",
    ".typ.xml": "--type-files",
    ".tll.xml": "--tllogic-files",
}


def cache_dir() -> Path:
    """Where built networks live (`$STAGE_SUMO_CACHE` or ~/.cache/stage-sumo)."""
    root = os.environ.get("STAGE_SUMO_CACHE") or Path.home() / ".cache" / "stage-sumo"
    return Path(root) / "networks"


def _sumo_version() -> str:
    try:
        from importlib.metadata import version

        return version("eclipse-sumo")
    except Exception:  # a SUMO from SUMO_HOME without the wheel
        return str(sumo_home())


def network_key(scenario: Scenario) -> str:
    digest = hashlib.sha256()
    for src in sorted(scenario.sources):
        digest.update(src.name.encode())
        digest.update(src.read_bytes())
    digest.update(" ".join(BASE_OPTIONS + scenario.netconvert_options).encode())
    digest.update(_sumo_version().encode())
    return digest.hexdigest()[:16]


def netconvert_command(scenario: Scenario, output: Path) -> list[str]:
    cmd = [sumo_binary("netconvert")]
    for src in scenario.sources:
        flag = next(f for suffix, f in _FLAG_FOR_SUFFIX.items() if src.name.endswith(suffix))
        cmd += [flag, str(src)]
    return cmd + list(BASE_OPTIONS) + list(scenario.netconvert_options) + ["--output-file", str(output)]


def build_network(scenario: Scenario) -> Path:
    """Path of the scenario's `.net.xml`: its `net_file`, or the build of its sources (built if the cache has none)."""
    if scenario.net_file is not None:
        return scenario.net_file
    target = cache_dir() / f"{scenario.name}-{network_key(scenario)}.net.xml"
    if target.is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)

    def run_netconvert(tmp: Path) -> None:
        env = dict(os.environ, SUMO_HOME=str(sumo_home()))
        proc = subprocess.run(netconvert_command(scenario, tmp), capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip() and "Warning" not in ln]
            msg = lines[0] if lines else f"exit code {proc.returncode}"
            raise UserError(f"netconvert failed on scenario '{scenario.name}' ({scenario.folder}): {msg}")

    atomic_write(target, run_netconvert)  # netconvert creates the file itself: the umask's mode
    return target
