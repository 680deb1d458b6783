"""Shadow-expert labels near the left turn's line: rows 0.05-4 m short of the conflict area, 1-3.5 m/s, a priority
vehicle 0.9-2.6 s away (give-way), by what moved the car (label = the expert drove, policy = a DAgger row).

    python docs/results/issue11/left_turn_near_line_labels.py DATA
"""
import json, numpy as np, pyarrow.parquet as pq, sys
root = sys.argv[1]
m = json.load(open(f"{root}/manifest.json"))
out = {}
for e in m["episodes"]:
    if not e["scenario"].startswith("left_turn"): continue
    t = pq.read_table(f"{root}/{e['file']}", columns=["obs_ego", "throttle", "brake", "executed_action"])
    ego = np.stack(t.column("obs_ego").to_numpy(zero_copy_only=False))
    jm, arr, gw, v = ego[:, 14], ego[:, 15], ego[:, 16], ego[:, 0]
    c = (gw > 0.5) & (jm > 0.05) & (jm < 4) & (arr > 0.9) & (arr < 2.6) & (v > 1.0) & (v < 3.5)
    kind = np.asarray(t.column("executed_action").to_pylist())
    thr, brk = t.column("throttle").to_numpy(), t.column("brake").to_numpy()
    for k in set(kind[c]):
        sel = c & (kind == k)
        o = out.setdefault(k, [[], []]); o[0].append(thr[sel]); o[1].append(brk[sel])
for k, (thr, brk) in out.items():
    thr, brk = np.concatenate(thr), np.concatenate(brk)
    print(k, "rows", len(thr), "label throttle>0.1:", f"{(thr > 0.1).mean():.2f}", "label brake>0.3:", f"{(brk > 0.3).mean():.2f}",
          "mean thr", f"{thr.mean():.2f}", "mean brk", f"{brk.mean():.2f}")
