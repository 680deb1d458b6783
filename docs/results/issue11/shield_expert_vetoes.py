"""How often would the shield change a scripted expert's action? The expert drives; the shield filters its actions in the
shadow (nothing it returns is executed) and counts the steps each part would change.
Usage: python docs/results/issue11/shield_expert_vetoes.py SCENARIO[,SCENARIO...] EPISODES [FIRST_SEED=300000]"""
import sys, collections
from stage_sumo.drivers.scripted import ScriptedDriver
from stage_sumo.drivers.shield import Shield
from stage_sumo.scenarios import EpisodeWorlds, resolve_scenario
from stage_sumo.sim.world import WorldConfig
scen = sys.argv[1].split(','); n = int(sys.argv[2]); first = int(sys.argv[3]) if len(sys.argv) > 3 else 300000
worlds = EpisodeWorlds(config=WorldConfig())
for sc in scen:
  for name in ("conservative", "normal", "aggressive"):
    counts = collections.Counter(); steps = 0; eps_with = collections.Counter(); outcomes = collections.Counter()
    for seed in range(first, first + n):
        world = worlds.get(resolve_scenario(sc), seed)
        world.reset(seed)
        drv = ScriptedDriver(name); drv.reset(world, seed)
        sh = Shield(); sh.reset()
        seen = set()
        while not world.state.done:
            a = drv.act(world)
            before = [len(p.vetoes) for p in sh.parts]
            sh.filter(world, a)
            for p, b in zip(sh.parts, before):
                if len(p.vetoes) > b:
                    counts[p.veto_label] += 1; seen.add(p.veto_label)
            world.step(a); steps += 1
        for l in seen: eps_with[l] += 1
        outcomes[world.state.outcome] += 1
    print(sc, name, "steps", steps, dict(counts), "episodes", dict(eps_with), dict(outcomes), flush=True)
