"""Observations: documented shapes, finite values, and that they show what they claim to."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import stage_sumo  # noqa: F401  (registers the gymnasium ids)
from core_helpers import RouteFollower, StandingFoe, empty_world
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
    assert obs["bev"].shape == (5, 32, 32)
    assert obs["ego"].shape == (18,)
    assert obs["lidar"].shape == (36,)
    assert obs["route"].shape == (5, 2)
    assert obs["history"].shape == (3, 10, 4)


def test_earlier_specs_get_their_own_observations_value_for_value():
    """Checkpoints trained before signals were observed (spec 2) get the 9-value ego vector and the 4-channel
    BEV, those trained before the junction features (spec 4) the 14-value one, and those trained before the
    next arrival (spec 5) the 17-value one: value for value the first entries of the current observations;
    each spec's config is rebuilt from its shapes."""
    from stage_sumo.observations import observation_config_for
    from stage_sumo.observations.spec import observation_spec_version_of

    old, spec4, spec5, new = (ObservationConfig(traffic_signals=False, junction_features=False),
                              ObservationConfig(junction_features=False), ObservationConfig(next_arrival=False),
                              ObservationConfig())
    assert observation_spec(old)["ego"]["shape"] == [9] and observation_spec(old)["bev"]["shape"] == [4, 64, 64]
    assert observation_spec(spec4)["ego"]["shape"] == [14] and observation_spec(spec5)["ego"]["shape"] == [17]
    assert observation_spec(new)["ego"]["shape"] == [18]
    for config, version in ((old, 2), (spec4, 4), (spec5, 5), (new, 6)):
        assert observation_spec_version_of(observation_spec(config)) == version
        assert observation_config_for(observation_spec(config)) == config
    with World("left_turn") as world:
        world.reset(seed=3)
        follower = RouteFollower(world, target_speed=8.0)
        for _ in range(20):
            world.step(follower.action())
        obs_old, obs_4, obs_5, obs_new = (ObservationBuilder(c).build(world) for c in (old, spec4, spec5, new))
        junction = world.state.safety.junction
    assert obs_old["ego"].shape == (9,) and obs_old["bev"].shape == (4, 64, 64)
    np.testing.assert_array_equal(obs_old["ego"], obs_new["ego"][:9])
    np.testing.assert_array_equal(obs_4["ego"], obs_new["ego"][:14])
    np.testing.assert_array_equal(obs_5["ego"], obs_new["ego"][:17])
    np.testing.assert_array_equal(obs_old["bev"], obs_new["bev"][:4])
    # No signal on left_turn: flags 0, the stop line at the range, nothing drawn.
    np.testing.assert_array_equal(obs_new["ego"][9:14], [0, 0, 0, 0, new.signal_range_m])
    assert obs_new["bev"][4].max() == 0
    # The left turn ahead is a give-way, at its path distance.
    assert obs_new["ego"][16] == 1.0 and obs_new["ego"][14] == np.float32(min(junction.distance_m, 100.0))


def test_bev_shows_road_ahead_and_route_but_not_the_ego():
    with World("straight") as world:
        world.reset(seed=2)
        obs = ObservationBuilder().build(world)
        bev = obs["bev"]
        assert set(np.unique(bev)) <= {0, 255}
        ego_row, ego_col = 48, 32
        assert bev[0, ego_row, ego_col] == 255 and bev[2, ego_row, ego_col] == 255  # on road, on route
        assert bev[0, :, 0].max() == 0  # 16 m to the left is off the road
        assert bev[3, ego_row - 3:ego_row + 4, ego_col - 1:ego_col + 2].max() == 0  # the ego is not drawn


def _bev_pixel(fwd_m: float, left_m: float, config: ObservationConfig) -> tuple[int, int]:
    """The BEV pixel (row, column) of a point `fwd_m` ahead of and `left_m` left of the ego, as the spec
    documents the image: heading up, the ego at row n * fraction, column n // 2, resolution m/px."""
    n, res = config.bev_size_px, config.bev_resolution_m
    return (int(math.floor(n * config.bev_ego_row_fraction - fwd_m / res)),
            int(math.floor(n // 2 - left_m / res)))


def test_bev_draws_each_vehicle_where_it_is_with_its_orientation():
    config = ObservationConfig()
    with empty_world("straight") as world:
        world.reset(seed=1)
        ego = world.ego
        c, s = math.cos(ego.heading), math.sin(ego.heading)

        def at(fwd, left):
            return ego.x + fwd * c - left * s, ego.y + fwd * s + left * c

        edges = list(world.roadmap.route_edges)
        # Ahead in the ego's lane, lengthwise; and ahead-left in the next lane, turned across it.
        ahead = StandingFoe(world, "ahead", edges, *at(12.0, 0.0), ego.heading)
        across = StandingFoe(world, "across", edges, *at(4.0, 3.5), ego.heading + math.pi / 2)
        ahead.hold(), across.hold()
        world.step(Action(0.0, 0.0, 1.0))
        ego = world.ego  # it rolled on while the two were placed: measure from where it is now
        vehicles = ObservationBuilder(config).build(world)["bev"][3]
    c, s = math.cos(ego.heading), math.sin(ego.heading)

    def rel(vid):
        x, y = (ahead if vid == "ahead" else across).centre
        return (x - ego.x) * c + (y - ego.y) * s, -(x - ego.x) * s + (y - ego.y) * c

    (fa, la), (fx, lx) = rel("ahead"), rel("across")
    assert vehicles[_bev_pixel(fa, la, config)] == 255
    assert vehicles[_bev_pixel(fa + 1.8, la, config)] == 255      # 4.5 m long, along the lane
    assert vehicles[_bev_pixel(fa, la + 1.5, config)] == 0        # 1.8 m wide
    assert vehicles[_bev_pixel(fx, lx, config)] == 255
    assert vehicles[_bev_pixel(fx, lx + 1.8, config)] == 255      # turned: its length runs sideways
    assert vehicles[_bev_pixel(fx + 1.5, lx, config)] == 0
    # Nothing else is drawn: about 2 x 4.5 m x 1.8 m of lit pixels (0.25 m2 each), give or take the edges.
    assert 45 <= int((vehicles == 255).sum()) <= 90
    rows, cols = np.nonzero(vehicles)
    near = [min(math.hypot(r - pr, col - pc) for pr, pc in (_bev_pixel(fa, la, config), _bev_pixel(fx, lx, config)))
            for r, col in zip(rows, cols)]
    assert max(near) <= 2.9 / config.bev_resolution_m  # within half a car's diagonal of a car centre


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


def test_the_history_holds_the_vehicles_within_its_range_and_old_specs_keep_their_100_m():
    """Spec version 4 draws the history's vehicles from 150 m (the world's context radius, what the scripted
    expert decides on); a checkpoint or dataset whose spec records no range gets the 100 m it was made with."""
    from stage_sumo.observations import observation_config_for

    spec = observation_spec()
    assert spec["history"]["range_m"] == 150.0 == World("straight").config.context_range_m
    legacy = {name: {k: v for k, v in entry.items() if k != "range_m"} for name, entry in spec.items()}
    assert observation_config_for(legacy).history_range_m == 100.0
    assert observation_config_for(spec).history_range_m == 150.0
    with World("left_turn") as world:
        world.reset(seed=3)
        follower = RouteFollower(world, target_speed=8.0)
        seen_far = False
        for _ in range(120):
            world.step(follower.action())
            t, ego = world.state.traffic, world.ego
            dist = np.sort(np.hypot(t.x - ego.x, t.y - ego.y)) if len(t) else np.zeros(0)
            for range_m in (30.0, 100.0, 150.0):
                history = ObservationBuilder(ObservationConfig(history_range_m=range_m)).build(world)["history"]
                present = int((np.abs(history[1:, -1]).sum(axis=1) > 0).sum())
                assert present == min(8, int((dist <= range_m).sum())), (range_m, dist)
            seen_far = seen_far or bool(np.any((dist > 100.0) & (dist <= 150.0)))
    assert seen_far  # the episode had oncoming vehicles between 100 and 150 m that only the new range holds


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
