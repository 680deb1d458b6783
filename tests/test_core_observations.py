"""Observations: documented shapes, finite values, and that they show what they claim to."""

from __future__ import annotations


import gymnasium as gym
import numpy as np
import pytest

import stage_sumo  # noqa: F401  (registers the gymnasium ids)
from core_helpers import RouteFollower, empty_world
from stage_sumo.observations import ObservationBuilder, ObservationConfig, observation_spec
from stage_sumo.sim.ego import Action
from stage_sumo.sim.world import World


@pytest.mark.parametrize("name", ["left_turn", "right_turn", "straight"])
def test_every_observation_has_its_documented_shape_and_finite_values(name):
    spec = observation_spec()
    builder = ObservationBuilder()
    with World(name) as world:
        world.reset(seed=7)
        follower = RouteFollower(world, target_speed=8.0)
        for _ in range(60):
            obs = builder.build(world)
            assert set(obs) == set(spec)
            for key, s in spec.items():
                assert obs[key].shape == tuple(s["shape"]), key
                assert obs[key].dtype == np.dtype(s["dtype"]), key
                assert np.isfinite(obs[key].astype(np.float64)).all(), key
            if world.step(follower.action()).done:
                break


def test_bev_sizes_follow_the_config():
    config = ObservationConfig(bev_size_px=32, lidar_beams=36, route_points=5, history_vehicles=2)
    with World("straight") as world:
        world.reset(seed=1)
        obs = ObservationBuilder(config).build(world)
    assert obs["bev"].shape == (4, 32, 32)
    assert obs["lidar"].shape == (36,)
    assert obs["route"].shape == (5, 2)
    assert obs["history"].shape == (3, 10, 4)


def test_bev_shows_road_ahead_route_and_a_vehicle_in_front():
    with World("straight") as world:
        world.reset(seed=2)  # the scenario puts a slow leader 25-45 m ahead in the ego's lane
        obs = ObservationBuilder().build(world)
        leader = world.state.traffic
        rel = np.hypot(leader.x - world.ego.x, leader.y - world.ego.y)
        bev = obs["bev"]
        assert set(np.unique(bev)) <= {0, 255}
        ego_row, ego_col = 48, 32
        assert bev[0, ego_row, ego_col] == 255 and bev[2, ego_row, ego_col] == 255  # on road, on route
        assert bev[0, :, 0].max() == 0  # 16 m to the left is off the road
        if (rel < 20).any():
            assert bev[3, :ego_row - 4, ego_col - 3:ego_col + 4].max() == 255
        assert bev[3, ego_row - 3:ego_row + 4, ego_col - 1:ego_col + 2].max() == 0  # the ego is not drawn


def test_lidar_sees_road_edges_and_a_vehicle_ahead():
    with empty_world("straight") as world:
        world.reset(seed=1)
        ego_pos = world.sumo.vehicle.getLanePosition("ego")
        world.sumo.vehicle.add("ahead", "route_ego", typeID="idm", depart="now", departLane="0",
                               departPos=f"{ego_pos + 60:.1f}", departSpeed="0")
        for _ in range(20):
            world.step(Action(0.0, 0.0, 0.2))
        world.sumo.vehicle.setSpeed("ahead", 0.0)
        lidar = ObservationBuilder().lidar(world, world.state)
        ahead = world.state.traffic
        true_gap = float(np.hypot(ahead.x[0] - world.ego.x, ahead.y[0] - world.ego.y)) - ahead.length[0] / 2
        assert lidar[0] == pytest.approx(true_gap, abs=0.1)  # beam 0 points straight ahead
        right, left = lidar[54], lidar[18]  # 270 and 90 degrees
        assert right == pytest.approx(1.75 + 0.5, abs=0.5)  # ego in the rightmost lane: the edge is ~1.75 m away
        assert left == pytest.approx(3.5 + 1.75 + 0.5, abs=0.5)


def test_route_points_run_ahead_and_history_holds_the_past():
    with World("left_turn") as world:
        world.reset(seed=3)
        follower = RouteFollower(world, target_speed=8.0)
        for _ in range(15):
            world.step(follower.action())
        obs = ObservationBuilder().build(world)
    route = obs["route"]
    assert route[0, 0] == pytest.approx(5.0, abs=0.6) and abs(route[0, 1]) < 0.5
    assert np.all(np.diff(route[:4, 0]) > 0)
    history = obs["history"]
    ego_track = history[0]
    np.testing.assert_allclose(ego_track[-1], [0, 0, 0, world.ego.speed], atol=1e-4)
    assert np.all(np.diff(ego_track[:, 0]) > 0)  # the ego moved forward in the last second
    assert ego_track[0, 0] < -4.0


def test_gymnasium_api():
    env = gym.make("stage_sumo/RightTurn-v0")
    try:
        obs, info = env.reset(seed=5)
        assert env.observation_space.contains(obs)
        assert info["outcome"] is None
        obs2, reward, terminated, truncated, info = env.step(np.array([0.0, 0.5, 0.0], dtype=np.float32))
        assert env.observation_space.contains(obs2)
        assert isinstance(reward, float) and not terminated and not truncated
        frame = env.render()
        assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8 and frame.max() > 0
        again, _ = env.reset(seed=5)
        np.testing.assert_array_equal(again["bev"], obs["bev"])
        np.testing.assert_array_equal(again["history"], obs["history"])
    finally:
        env.close()
