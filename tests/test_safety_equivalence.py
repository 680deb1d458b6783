"""The fast safety monitor against the reference hot paths, on recorded real SUMO episodes.

Every per-step measure (TTC and its vehicle, DRAC, forced braking and its vehicle, PET, the
conflict and wrong-way events) and every episode report must be equal, not close: TTC lives on a
0.1 s grid and the events are discrete, so a fast path that culls a vehicle it should not, or
picks another first hit, shows here. Recorded on the three bundled scenarios and a generated
4-lane `straight` map (lane changes), with the world's own (fast) monitor, then replayed through
`ReferenceSafetyMonitor`; and both replayed on the same states with 30 more vehicles around the
ego (off every lane, in between, in the corridors), which the recorded traffic rarely has.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from stage_sumo.drivers.scripted import ScriptedDriver
from stage_sumo.scenarios.resolve import resolve_scenario
from stage_sumo.sim.safety import SafetyMonitor
from stage_sumo.sim.safety_reference import ReferenceSafetyMonitor, monitor_for, record_frames, replay
from stage_sumo.sim.world import TrafficSnapshot, World, WorldConfig

STRAIGHT_MAP_SEED = 301813
"""A 4-lane two-way generated map whose aggressive episode changes lanes beside passing traffic (301801 was, until
the spawn began removing the follower whose IDM braked hard for the new ego: it left no collision course)."""


def fields(step) -> tuple:
    """A SafetyStep as a tuple that compares NaN equal to NaN (PET is NaN at most steps); the junction ahead
    too, whose arrival times use the foes the monitor's (fast or reference) `_locate` placed."""
    def key(v):
        return "nan" if isinstance(v, float) and math.isnan(v) else v
    return tuple(key(getattr(step, f)) for f in ("min_ttc_s", "ttc_vehicle", "max_drac_mps2", "max_decel_caused",
                                                 "decel_vehicle", "pet_s", "conflict", "wrong_way", "red_light",
                                                 "junction"))


def crowded(frames: list, seed: int) -> list:
    """The frames with 30 random vehicles around the ego (same ones each step, moving; no lane known)."""
    rng = np.random.default_rng(seed)
    k = 30
    offsets = rng.uniform(-35, 35, (k, 2))
    heading, speed = rng.uniform(-math.pi, math.pi, k), rng.uniform(0, 15, k)
    length, width = rng.uniform(3, 12, k), rng.uniform(1.5, 2.6, k)
    accel = rng.uniform(-8, 1, k)
    out = []
    for i, (episode, t, ego, lane, traffic, signal) in enumerate(frames):
        jitter = 0.3 * np.sin(0.1 * i + np.arange(k))
        extra = TrafficSnapshot(ids=[f"r{j}" for j in range(k)], x=ego.x + offsets[:, 0] + jitter,
                                y=ego.y + offsets[:, 1] - jitter, heading=heading + 0.02 * jitter, speed=speed,
                                length=length, width=width, accel=accel, lane_ids=[""] * k)
        both = TrafficSnapshot(ids=traffic.ids + extra.ids, x=np.concatenate([traffic.x, extra.x]),
                               y=np.concatenate([traffic.y, extra.y]),
                               heading=np.concatenate([traffic.heading, extra.heading]),
                               speed=np.concatenate([traffic.speed, extra.speed]),
                               length=np.concatenate([traffic.length, extra.length]),
                               width=np.concatenate([traffic.width, extra.width]),
                               accel=np.concatenate([traffic.accel, extra.accel]),
                               lane_ids=traffic.lane_ids + extra.lane_ids)
        out.append((episode, t, ego, lane, both, signal))
    return out


@pytest.fixture(scope="module", params=["left_turn", "right_turn", "straight", "straight_map"])
def recording(request):
    """(world, frames, the world's own measures) of an aggressive scripted run; conflicts recorded, not ended on."""
    if request.param == "straight_map":
        scenario, seed, steps = resolve_scenario(f"straight:{STRAIGHT_MAP_SEED}").scenario(), STRAIGHT_MAP_SEED, 420
    else:
        scenario, seed, steps = request.param, 3, 400
    with World(scenario, config=WorldConfig(conflict_ends_episode=False)) as world:
        frames, measured, _ = record_frames(world, ScriptedDriver("aggressive"), seed, steps)
    return world, frames, measured


def test_the_fast_monitor_measures_what_the_reference_does(recording):
    world, frames, measured = recording
    steps, ref_reports, _ = replay(monitor_for(world, ReferenceSafetyMonitor), frames)
    assert len(steps) == len(measured) > 100
    mismatches = [(i, fields(a), fields(b)) for i, (a, b) in enumerate(zip(measured, steps)) if fields(a) != fields(b)]
    assert not mismatches, mismatches[:3]
    assert replay(monitor_for(world, SafetyMonitor), frames)[1] == ref_reports
    assert any(math.isfinite(s.min_ttc_s) for s in steps)  # vehicles on a collision course were measured


def test_the_fast_monitor_agrees_in_a_crowd(recording):
    world, frames, _ = recording
    busy = crowded(frames, seed=7)
    fast, fast_reports, _ = replay(monitor_for(world, SafetyMonitor), busy)
    ref, ref_reports, _ = replay(monitor_for(world, ReferenceSafetyMonitor), busy)
    mismatches = [(i, fields(a), fields(b)) for i, (a, b) in enumerate(zip(fast, ref)) if fields(a) != fields(b)]
    assert not mismatches, mismatches[:3]
    assert fast_reports == ref_reports
    assert sum(s.ttc_vehicle is not None and s.ttc_vehicle.startswith("r") for s in ref) > 20
    assert sum(s.decel_vehicle is not None and s.decel_vehicle.startswith("r") for s in ref) > 20
