"""Helpers for the co-simulation core tests: drive the ego along its route with real controls."""

from __future__ import annotations

import dataclasses
import math

from stage_sumo.drivers.control import curvature_speed_limit, speed_control, track_path
from stage_sumo.sim.ego import Action
from stage_sumo.sim.geometry import heading_to_sumo_angle
from stage_sumo.sim.scenario import load_scenario
from stage_sumo.sim.world import World


class RouteFollower:
    """Tracks the route's default lanes and holds a target speed (tests set `target_speed`)."""

    def __init__(self, world: World, target_speed: float = 8.0):
        self.world = world
        self.path = world.roadmap.lane_path_line(world.roadmap.default_lane_path())
        self.s = None
        self.target_speed = target_speed

    def action(self) -> Action:
        steer, self.s = track_path(self.world.ego, self.path, self.world.params, s_hint=self.s)
        target = min(self.target_speed, curvature_speed_limit(self.path, self.s, 25.0, 2.0))
        throttle, brake = speed_control(self.world.ego.speed, target, self.world.params)
        if self.target_speed == 0.0:
            throttle, brake = 0.0, 1.0
        return Action(steer, throttle, brake)

    def path_point(self, s: float) -> tuple[float, float]:
        x, y = self.path.sample([s])[0]
        return float(x), float(y)


def empty_world(name: str) -> World:
    """The scenario's network and ego with no background traffic, for controlled set-ups."""
    scenario = load_scenario(name)
    traffic = dataclasses.replace(scenario.traffic, flows=(), slow_leaders=(), warmup_s=0.0)
    return World(dataclasses.replace(scenario, traffic=traffic))


def heading_between(a, b) -> float:
    return math.atan2(b[1] - a[1], b[0] - a[0])


class StandingFoe:
    """A vehicle held still at a pose: its centre at (x, y), facing `heading`.

    SUMO re-aligns a parked vehicle with its lane, so the pose is written again before every step.
    """

    def __init__(self, world, vid: str, route: list[str], x: float, y: float, heading: float):
        self.world, self.vid = world, vid
        world.sumo.route.add(f"{vid}_route", route)
        world.sumo.vehicle.add(vid, f"{vid}_route", typeID="idm", depart="now", departSpeed="0")
        world.step(Action(0.0, 0.0, 1.0))  # inserts it
        self.length_m = world.sumo.vehicle.getLength(vid)
        half = self.length_m / 2
        self.centre = (x, y)
        self.front = (x + half * math.cos(heading), y + half * math.sin(heading), heading_to_sumo_angle(heading))
        world.sumo.vehicle.setSpeedMode(vid, 0)
        world.sumo.vehicle.setSpeed(vid, 0.0)
        self.hold()
        world.step(Action(0.0, 0.0, 1.0))
        assert vid in world.state.traffic.ids

    def hold(self) -> None:
        self.world.sumo.vehicle.moveToXY(self.vid, "", -1, *self.front, 2)
