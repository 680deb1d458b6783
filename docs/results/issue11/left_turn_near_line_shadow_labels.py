"""The shadow expert's labels where the bundled policy creeps toward the left turn's conflict area, in closed loop.

    python docs/results/issue11/left_turn_near_line_shadow_labels.py

Drives the bundled model at styles -1 / 0 / 1 on seeds 61000-61029 with a scripted expert of the style's
aggressiveness in the shadow (as a DAgger round labels), and counts, in rows 0.05-4 m short of the area at
1-3.5 m/s with a priority car 0.9-2.6 s away, the expert's label (go: throttle > 0.1, brake: > 0.3, else coast)
by the term of its longitudinal control that set it (`ScriptedDriver._longitudinal`).
"""
import sys, torch, math
torch.set_num_threads(1)
from stage_sumo.checkpoints import load_policy_or_fail
from stage_sumo.drivers.factory import POLICY_DRIVER, DriverSpec, make_driver
from stage_sumo.drivers.recovery import expert_aggressiveness
from stage_sumo.drivers.scripted import ScriptedDriver
from stage_sumo.sim.world import World
policy = load_policy_or_fail(None)
import collections
LAST = {}
_orig = ScriptedDriver._longitudinal
def _wrapped(self, world, near):
    out = _orig(self, world, near); LAST['out'] = out; return out
ScriptedDriver._longitudinal = _wrapped
COUNT = collections.Counter()
with World("left_turn") as world:
    for style in (-1.0, 0.0, 1.0):
        for seed in range(61000, 61030):
            driver = make_driver(DriverSpec(POLICY_DRIVER, style=style, execute="controls"), policy=policy)
            expert = ScriptedDriver(aggressiveness=expert_aggressiveness(style))
            state = world.reset(seed); driver.reset(world, seed); expert.reset(world, seed)
            while not state.done:
                before = set(expert._committed)
                a = driver.act(world); e = expert.act(world)
                j = state.safety.junction; v = world.ego.speed
                if j.give_way and j.distance_m < 4 and 0.9 < j.priority_arrival_s < 2.6 and 1.0 < v < 3.5 and j.distance_m > 0.05:
                    COUNT[(LAST['out'][1], 'go' if e.throttle > 0.1 else 'brake' if e.brake > 0.3 else 'coast')] += 1
                if False:
                    jm = expert._current.junctions[0]
                    front = expert.s + world.params.length_m / 2
                    print(style, seed, state.step, f"v={v:.2f} jm={j.distance_m:.2f} arr={j.priority_arrival_s:.2f} front={front:.1f} zones={[round(c.ego_in_s,1) for c in jm.conflicts]} entry={jm.entry_s:.1f} committed={expert._committed} going={expert._going} wait={expert._wait_s:.1f} dec={expert.decisions[-1] if expert.decisions else None} thr={e.throttle:.2f}")
                state = world.step(a)

for k, v in sorted(COUNT.items()): print(k, v)
