"""Helpers for the parallel-backend tests: a small collect command, byte comparison, killing a worker mid-run."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

from stage_sumo.collect.runner import CollectConfig, collect

SCENARIO = "right_turn"
EPISODES = 4
SEED = 21


def collect_config(out: Path, **overrides) -> CollectConfig:
    """`stage-sumo collect --driver mixed --scenario right_turn --episodes 4 --seed 21 --no-progress`."""
    options = {"driver": "mixed", "scenarios": (SCENARIO,), "episodes": EPISODES, "seed": SEED, "progress": False}
    return CollectConfig(out=out, **{**options, **overrides})


def dataset_bytes(out: Path) -> dict[str, bytes]:
    """Every file a collection leaves (episode files and the manifest), by relative path."""
    files = sorted((out / "episodes").glob("*.parquet")) + [out / "manifest.json"]
    return {str(p.relative_to(out)): p.read_bytes() for p in files}


def finished_episodes(out: Path) -> int:
    try:
        return len(json.loads((out / "manifest.json").read_text())["episodes"])
    except (OSError, ValueError, KeyError):
        return 0


class WorkerKiller(threading.Thread):
    """Sends SIGKILL to one worker process once `out` holds a finished episode (so the run is mid-way).

    `find_workers()` lists the pids of the processes that are running an episode right now.
    """

    def __init__(self, out: Path, find_workers, timeout_s: float = 120.0):
        super().__init__(daemon=True)
        self.out, self.find_workers, self.timeout_s = out, find_workers, timeout_s
        self.killed: int | None = None
        self._stop_event = threading.Event()

    def run(self) -> None:
        deadline = time.monotonic() + self.timeout_s
        while not self._stop_event.is_set() and time.monotonic() < deadline:
            busy = self.find_workers()
            if self.killed is None and busy and finished_episodes(self.out) >= 1:
                self.killed = busy[0]
                os.kill(self.killed, signal.SIGKILL)
            time.sleep(0.02)

    def stop(self) -> None:
        self._stop_event.set()
        self.join(10)
