"""The fast history (a ring written as the world steps, `observations.tracks`) against the reference history.

Recorded SUMO episodes (tests/test_observation_equivalence.py) hold a few dozen vehicles; here a long
synthetic episode sends hundreds of vehicles through the window, far more than the ring's first slots,
some leaving and coming back (within the window and after it), so slots are reclaimed and the ring
grows while the history is read: a reused slot must never show its previous vehicle's rows.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from stage_sumo.observations import ObservationBuilder, ObservationConfig
from stage_sumo.observations.reference import ReferenceObservationBuilder
from stage_sumo.observations.tracks import INITIAL_SLOTS
from stage_sumo.sim.ego import EgoState
from stage_sumo.sim.world import TrafficSnapshot

CONFIG = ObservationConfig(history_steps=10, history_vehicles=8, history_range_m=60.0)


def synthetic_episode(steps: int, seed: int) -> list[SimpleNamespace]:
    """States (ego, traffic) of an episode whose vehicles come and go: ~100 around at a time, a few hundred in all."""
    rng = np.random.default_rng(seed)
    alive: dict[str, np.ndarray] = {}
    away: dict[str, int] = {}  # vehicles that left, and when: some come back
    next_id, states = 0, []
    for k in range(steps):
        for vid in list(alive):
            if rng.random() < 0.1:
                away[vid] = k
                del alive[vid]
        for vid, left in list(away.items()):
            if rng.random() < 0.01:  # back after any gap, inside the window or beyond it
                alive[vid] = rng.uniform(-50, 50, 4)
                del away[vid]
        while len(alive) < 100:
            alive[f"v{next_id}"] = rng.uniform(-50, 50, 4)
            next_id += 1
        ids = list(alive)
        rng.shuffle(ids)  # a snapshot's order is SUMO's, not stable
        rows = np.array([alive[vid] + rng.normal(0, 0.3, 4) for vid in ids])
        for vid, row in zip(ids, rows):
            alive[vid] = row
        n = len(ids)
        traffic = TrafficSnapshot(ids=ids, x=rows[:, 0].copy(), y=rows[:, 1].copy(), heading=rows[:, 2].copy(),
                                  speed=np.abs(rows[:, 3]), length=np.full(n, 4.5), width=np.full(n, 1.8))
        ego = EgoState(x=float(rng.normal(0, 1)), y=float(rng.normal(0, 1)), heading=float(rng.uniform(-3, 3)),
                       speed=float(rng.uniform(0, 15)))
        states.append(SimpleNamespace(ego=ego, traffic=traffic))
    return states


def test_the_ring_history_equals_the_reference_as_vehicles_come_and_go():
    states = synthetic_episode(600, seed=1)
    fast, ref = ObservationBuilder(CONFIG), ReferenceObservationBuilder(CONFIG)
    history: list = []
    filled = 0
    for k, state in enumerate(states):
        history.append(state)
        world = SimpleNamespace(history=history)
        got, want = fast.history(world, state), ref.history(world, state)
        assert got.dtype == want.dtype and got.shape == want.shape
        assert np.array_equal(got, want), f"step {k}: {int((got != want).any(axis=-1).sum())} cells differ"
        filled += int(want[1:].any(axis=-1).sum())
        if k == 5:  # the same state twice: read again, not written twice
            assert np.array_equal(fast.history(world, state), want)
    assert filled > 500 * 8 * 5  # the vehicles' rows were there to compare, not zeros
    slots = len(fast._tracks.stamps)
    assert slots > INITIAL_SLOTS  # ~100 vehicles at a time: the ring grew
    assert len({vid for s in states for vid in s.traffic.ids}) > 2 * slots  # and slots were reused


def test_the_ring_follows_a_history_that_jumps_or_restarts():
    """Frames out of order, a restarted episode, another builder's world: rebuilt from the window."""
    states = synthetic_episode(60, seed=2)
    fast, ref = ObservationBuilder(CONFIG), ReferenceObservationBuilder(CONFIG)
    for end in (30, 31, 12, 13, 59, 1, 2, 40, 45, 3):
        world = SimpleNamespace(history=states[:end])
        state = states[end - 1]
        assert np.array_equal(fast.history(world, state), ref.history(world, state)), end


@pytest.mark.parametrize("replace", ["newest", "older"])
def test_a_replaced_state_is_not_mistaken_for_the_next_step(replace):
    states = synthetic_episode(30, seed=3)
    fast, ref = ObservationBuilder(CONFIG), ReferenceObservationBuilder(CONFIG)
    history = list(states[:20])
    fast.history(SimpleNamespace(history=history), history[-1])
    other = synthetic_episode(30, seed=4)
    if replace == "newest":
        history = history[:-1] + [other[19]]
    else:  # the same length plus one, but the state before the newest is not the one written
        history = history[:-2] + [other[18], other[19], other[20]]
    world = SimpleNamespace(history=history)
    assert np.array_equal(fast.history(world, history[-1]), ref.history(world, history[-1]))
