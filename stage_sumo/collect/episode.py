"""Drive one episode and turn it into the rows of an episode file (plus its manifest entry).

Row t holds the state at step t, every observation computed from it, the
action the driver chose from it as the label, and the action executed (which
moves the ego from t to t + 1; the same unless the driver perturbs its action
or a policy drives with an expert in the shadow: `drivers.recovery`); the
terminal state has no action and is not a row, but its pose still ends the
trajectory targets of the last rows.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from stage_sumo.collect.format import EPISODE_METADATA_KEY, FUTURE_STEPS, SCALAR_COLUMNS, arrow_schema, episode_id
from stage_sumo.episode_metrics import EpisodeMetrics
from stage_sumo.drivers.base import LabelledAction
from stage_sumo.observations import ObservationBuilder
from stage_sumo.scenarios.generate import map_record
from stage_sumo.sim.ego import Action


@dataclass(frozen=True)
class CollectJob:
    """One episode to collect: what the manifest will say about it before it is driven."""

    scenario: str
    driver: str
    seed: int
    index: int
    base_seed: int
    aggressiveness: float | None = None
    """Fixed scripted aggressiveness; None for `mixed` (drawn from the seed) and for people."""
    human: bool = False

    @property
    def episode_id(self) -> str:
        return episode_id(self.scenario, self.driver, self.seed)

    @property
    def file(self) -> str:
        return f"episodes/{self.episode_id}.parquet"


@dataclass
class RecordedEpisode:
    table: pa.Table
    entry: dict
    """The manifest entry (episode_id, file, scenario, driver, aggressiveness, seed, steps, outcome, human, ...)."""


def future_targets(poses: np.ndarray, rows: int, steps: int = FUTURE_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """Trajectory targets: positions at t+1..t+steps in the ego frame at t, last pose repeated past the end.

    `poses` [rows + 1, 3] = (x, y, heading) of every state including the terminal one.
    Returns (targets [rows, steps, 2] float32, valid [rows] int8).
    """
    t = np.arange(rows)
    idx = np.minimum(t[:, None] + np.arange(1, steps + 1)[None, :], len(poses) - 1)
    d = poses[idx, :2] - poses[t, None, :2]
    c, s = np.cos(poses[t, 2])[:, None], np.sin(poses[t, 2])[:, None]
    local = np.stack([d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c], axis=-1)
    valid = np.minimum(steps, len(poses) - 1 - t).astype(np.int8)
    return local.astype(np.float32), valid


def record_episode(world, driver, builder: ObservationBuilder, job: CollectJob, on_step=None) -> RecordedEpisode:
    """Reset, drive until the episode ends, and build the episode table.

    `on_step(world)` is called after every step (the progress bar counts steps there).
    """
    state = world.reset(job.seed)
    driver.reset(world, job.seed)
    spec = builder.spec
    capacity = world.max_steps + 1
    obs_buffers = {name: np.empty((capacity, int(np.prod(e["shape"]))), dtype=e["dtype"]) for name, e in spec.items()}
    scalars: dict[str, list] = {name: [] for name, _ in SCALAR_COLUMNS}
    poses = [(state.ego.x, state.ego.y, state.ego.heading)]
    metrics = EpisodeMetrics(step_length_s=world.config.step_length_s)
    k = 0
    while not state.done or k == 0:
        obs = builder.build(world)
        action = driver.act(world) if not state.done else Action()  # a spawn that ends at once still gets a row
        labelled = getattr(driver, "last_labelled", None) if not state.done else None
        if labelled is None:
            labelled = LabelledAction(executed=action, label=action, executed_action="label")
        for name, value in obs.items():
            obs_buffers[name][k] = value.reshape(-1)
        _append_scalars(scalars, state, labelled)
        metrics.observe(world, state, action)
        k += 1
        if state.done:
            break
        state = world.step(action)
        poses.append((state.ego.x, state.ego.y, state.ego.heading))
        if on_step is not None:
            on_step(world)
    outcome = state.outcome
    aggressiveness = float(driver.aggressiveness)
    ended_at_spawn = len(poses) == k  # the terminal-row case: no future at all
    if ended_at_spawn:
        poses.append(poses[-1])
    targets, valid = future_targets(np.asarray(poses, dtype=np.float64), k)
    if ended_at_spawn:
        valid[:] = 0
    executed = Counter(scalars["executed_action"])
    entry = {
        "episode_id": job.episode_id, "file": job.file, "scenario": job.scenario, "driver": job.driver,
        "aggressiveness": None if math.isnan(aggressiveness) else round(aggressiveness, 6),
        "seed": int(job.seed), "steps": int(k), "outcome": outcome, "human": bool(job.human),
        "base_seed": int(job.base_seed), "index": int(job.index), "metrics": metrics.finish(),
        "executed_actions": {name: int(executed[name]) for name in sorted(executed)},
    }
    entry.update(getattr(driver, "episode_info", lambda: {})())
    if world.scenario.generated:  # a generated map: which one, so the dataset can rebuild it
        entry["map"] = map_record(world.scenario)
    columns = {
        "episode_id": [job.episode_id] * k, "scenario": [job.scenario] * k, "driver": [job.driver] * k,
        "aggressiveness": np.full(k, aggressiveness), "seed": np.full(k, job.seed, dtype=np.int64),
        "outcome": [outcome] * k, **{n: v for n, v in scalars.items() if n not in _CONSTANT},
    }
    schema = arrow_schema(builder.config)
    arrays = []
    for name, dtype in SCALAR_COLUMNS:
        arrays.append(pa.array(columns[name], type=dtype))
    for name, e in spec.items():
        flat = obs_buffers[name][:k]
        arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat.shape[1]))
    arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(targets.reshape(-1)), FUTURE_STEPS * 2))
    arrays.append(pa.array(valid, type=pa.int8()))
    table = pa.Table.from_arrays(arrays, schema=schema)
    table = table.replace_schema_metadata({EPISODE_METADATA_KEY: json.dumps(entry, sort_keys=True).encode()})
    return RecordedEpisode(table=table, entry=entry)


_CONSTANT = {"episode_id", "scenario", "driver", "aggressiveness", "seed", "outcome"}


def _append_scalars(cols: dict[str, list], s, labelled: LabelledAction) -> None:
    e = s.ego
    action, executed = labelled.label, labelled.executed
    cols["step"].append(s.step)
    cols["t"].append(s.t)
    cols["x"].append(e.x)
    cols["y"].append(e.y)
    cols["heading"].append(e.heading)
    cols["speed"].append(e.speed)
    cols["accel"].append(e.accel)
    cols["yaw_rate"].append(e.yaw_rate)
    cols["steer"].append(action.steer)
    cols["throttle"].append(action.throttle)
    cols["brake"].append(action.brake)
    cols["executed_steer"].append(executed.steer)
    cols["executed_throttle"].append(executed.throttle)
    cols["executed_brake"].append(executed.brake)
    cols["executed_action"].append(labelled.executed_action)
    cols["lane_id"].append(s.lane_id)
    cols["lane_offset"].append(s.lane_offset)
    cols["heading_error"].append(s.heading_error)
    cols["gap"].append(s.gap)
    cols["progress"].append(s.progress_m)
    cols["progress_fraction"].append(s.progress_fraction)
    ttc = s.safety.min_ttc_s
    cols["min_ttc_s"].append(ttc if math.isfinite(ttc) else None)  # null: nobody on a collision course
    cols["max_decel_caused"].append(s.safety.max_decel_caused)
    cols["conflict"].append(s.safety.conflict is not None)
