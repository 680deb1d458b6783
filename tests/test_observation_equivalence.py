"""The fast observation builder against the reference implementation, on recorded real SUMO states.

Rasters must agree bit for bit, lidar within 1e-4 m, and route / ego / history exactly (float32);
a default and a non-default ObservationConfig (other sizes, resolution, range, beam and vehicle
counts), so a fast path that hard-codes a size fails here.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from signal_fixtures import NS_GREEN, hold_phase, signal_scenario
from stage_sumo.drivers.scripted import ScriptedDriver
from stage_sumo.observations import ObservationBuilder, ObservationConfig
from stage_sumo.observations.reference import ReferenceObservationBuilder
from stage_sumo.sim.world import TrafficSnapshot, World

LIDAR_TOLERANCE_M = 1e-4
CONFIGS = {
    "default": ObservationConfig(),
    "other sizes": ObservationConfig(bev_size_px=80, bev_resolution_m=0.4, bev_ego_row_fraction=0.6, lidar_beams=45,
                                     lidar_range_m=70.0, route_points=7, route_spacing_m=3.0, history_steps=6,
                                     history_vehicles=6, history_range_m=30.0),
}


def record(name: str, steps: int, seed: int, on_reset=None) -> list[SimpleNamespace]:
    """What a builder reads (state, history, road map) after each step of a scripted episode run."""
    frames = []
    with World(name) as world:
        driver = ScriptedDriver("aggressive")
        episode_seed = seed
        world.reset(episode_seed)
        if on_reset is not None:
            on_reset(world)
        driver.reset(world, episode_seed)
        for _ in range(steps):
            state = world.step(driver.act(world))
            frames.append(SimpleNamespace(state=state, history=list(world.history), roadmap=world.roadmap))
            if state.done:
                episode_seed += 1
                world.reset(episode_seed)
                driver.reset(world, episode_seed)
                frames.append(SimpleNamespace(state=world.state, history=list(world.history), roadmap=world.roadmap))
    return frames


@pytest.fixture(scope="module", params=["left_turn", "right_turn", "straight", "signal_cross"])
def frames(request, tmp_path_factory):
    if request.param == "signal_cross":  # red for the ego's first 12 s: the stop line is drawn on the way in
        folder = signal_scenario(tmp_path_factory.mktemp("signal_cross"),
                                 flows="[{id: oncoming, route: [E2C, C2W], vehicles_per_hour: 900}]")
        return record(str(folder), steps=220, seed=3, on_reset=lambda world: hold_phase(world, NS_GREEN, 12.0))
    return record(request.param, steps=220, seed=3)


def crowded(frame: SimpleNamespace, rng: np.random.Generator) -> SimpleNamespace:
    """The frame with 40 random vehicles around the ego (many partly outside the image, some under it)."""
    ego = frame.state.ego
    k = 40
    traffic = TrafficSnapshot(ids=[f"r{i}" for i in range(k)], x=ego.x + rng.uniform(-40, 40, k),
                              y=ego.y + rng.uniform(-40, 40, k), heading=rng.uniform(-4, 4, k),
                              speed=rng.uniform(0, 15, k), length=rng.uniform(3, 12, k), width=rng.uniform(1.5, 2.6, k))
    state = dataclasses.replace(frame.state, traffic=traffic)
    return SimpleNamespace(state=state, history=frame.history[:-1] + [state], roadmap=frame.roadmap)


def assert_same(fast: dict, ref: dict, where: str) -> None:
    assert fast.keys() == ref.keys()
    for name in fast:
        assert fast[name].dtype == ref[name].dtype and fast[name].shape == ref[name].shape, (name, where)
    assert np.array_equal(fast["bev"], ref["bev"]), f"BEV differs in {int((fast['bev'] != ref['bev']).sum())} px ({where})"
    assert np.abs(fast["lidar"] - ref["lidar"]).max() <= LIDAR_TOLERANCE_M, where
    for name in ("ego", "route", "history"):
        assert np.array_equal(fast[name], ref[name]), (name, where)


@pytest.mark.parametrize("config_name", list(CONFIGS))
def test_fast_observations_equal_the_reference_on_recorded_states(frames, config_name):
    config = CONFIGS[config_name]
    fast, ref = ObservationBuilder(config), ReferenceObservationBuilder(config)
    vehicle_px = lidar_on_vehicles = stop_line_px = 0
    for i, frame in enumerate(frames):
        f, r = fast.build(frame), ref.build(frame)
        assert_same(f, r, f"step {i}")
        vehicle_px += int((r["bev"][3] > 0).sum())
        stop_line_px += int((r["bev"][4] > 0).sum())
    rng = np.random.default_rng(0)
    for i, frame in enumerate(frames[::10]):
        busy = crowded(frame, rng)
        f, r = fast.build(busy), ref.build(busy)
        assert_same(f, r, f"crowded frame {i}")
        lidar_on_vehicles += int((r["lidar"] < ref.lidar(SimpleNamespace(roadmap=busy.roadmap), dataclasses.replace(
            busy.state, traffic=TrafficSnapshot.empty()))).sum())
    # The comparison covered what matters: vehicles in the raster and beams stopped by vehicles.
    assert vehicle_px > 0 and lidar_on_vehicles > 0
    if frames[0].roadmap.scenario.name == "signal_cross":
        assert stop_line_px > 0
