import sys
from stage_sumo.bench import bench_scenario
for sc in sys.argv[1].split(","):
    r = bench_scenario(sc, int(sys.argv[2]), 0)
    print(sc, round(r["env_steps_per_s"]), flush=True)
