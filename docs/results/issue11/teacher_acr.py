"""Strict completion of the shadow expert itself at each style's aggressiveness (eleventh session).

    for a in 0.05 0.275 0.5 0.725 0.95; do
      stage-sumo collect --driver normal --aggressiveness $a \
        --scenario all,left_turn:random,right_turn:random,straight:random --episodes 60 --seed 700 \
        --out /tmp/teacher_$a --workers 2
    done
    python docs/results/issue11/teacher_acr.py /tmp/teacher_0.05 /tmp/teacher_0.275 ...

0.05 + 0.45 (s + 1) is `expert_aggressiveness(s)` for the evaluated styles -1, -0.5, 0, 0.5, 1: the expert a DAgger
round labels each style with. A conflict ends a collected episode, as in eval, so the route fraction reached is
the strict completion the eval reports (a completed episode 1).
"""
import collections
import json
import sys

import pyarrow.parquet as pq

for folder in sys.argv[1:]:
    manifest = json.load(open(f"{folder}/manifest.json"))
    route, outcomes = collections.defaultdict(list), collections.Counter()
    for episode in manifest["episodes"]:
        done = 1.0 if episode["outcome"] == "completed" else float(
            pq.read_table(f"{folder}/{episode['file']}", columns=["progress_fraction"]).column(0).to_numpy()[-1])
        route[episode["scenario"]].append(done)
        outcomes[episode["outcome"]] += 1
    every = [r for rs in route.values() for r in rs]
    aggressiveness = manifest["episodes"][0]["aggressiveness"]
    print(f"aggressiveness {aggressiveness}: strict ACR {100 * sum(every) / len(every):.1f} % over {len(every)}; "
          + ", ".join(f"{k} {100 * sum(v) / len(v):.1f}" for k, v in route.items()) + f"; {dict(outcomes)}")
