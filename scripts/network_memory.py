"""Peak memory of a scenario's road geometry and raster (the corridor around the ego route), per scenario.

Usage: python scripts/network_memory.py SCENARIO [SCENARIO ...]
  (any --scenario item: a folder, a YAML path, a directory of them as `stage-sumo scenarios discover` writes)

Each scenario is measured in a fresh process, in stages, with the Linux peak-RSS counter (VmHWM) reset
before each stage (/proc/self/clear_refs), so a stage's peak is its own:
  net      reading the .net.xml with sumolib (the whole network: the connections and right of way are needed)
  geometry the RoadMap: car lanes in the corridor, route, reference path, segment index
  raster   the bird's-eye raster of the corridor
It prints MB above the process's resident memory before the stage, the corridor's size against the whole
network's, and what a whole-network raster would need (width x height bytes, one byte per pixel, before
PIL's and the seam filling's temporaries, which about triple it).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def _rss_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(field)


def _reset_peak() -> None:
    Path("/proc/self/clear_refs").write_text("5")


def measure(spec: str) -> dict:
    import numpy as np

    from stage_sumo.scenarios import resolve_scenario
    from stage_sumo.sim.netbuild import build_network
    from stage_sumo.sim.netfiles import read_net
    from stage_sumo.sim.roadmap import RASTER_RESOLUTION_M, RoadMap

    scenario = resolve_scenario(spec).scenario(0)
    net_file = build_network(scenario)
    out = {"scenario": scenario.name, "net_file": str(net_file), "net_file_mb": net_file.stat().st_size / 1e6}
    stages = {}
    base = _rss_kb("VmRSS")
    _reset_peak()
    net = read_net(net_file)
    stages["net"] = (_rss_kb("VmHWM") - base) / 1024
    base = _rss_kb("VmRSS")
    _reset_peak()
    roadmap = RoadMap(net_file, scenario, net=net)
    stages["geometry"] = (_rss_kb("VmHWM") - base) / 1024
    base = _rss_kb("VmRSS")
    _reset_peak()
    raster = roadmap.raster
    stages["raster"] = (_rss_kb("VmHWM") - base) / 1024
    out["stages_mb"] = stages
    car_lanes = [l for e in net.getEdges(withInternal=True) for l in e.getLanes() if l.allows("passenger")]
    out["lanes_kept"], out["car_lanes_in_network"] = len(roadmap.lanes), len(car_lanes)
    h, w = raster.layers.shape
    out["raster_px"] = [w, h]
    pts = np.array([p for l in car_lanes for p in l.getShape()])
    whole = np.ceil((pts.max(axis=0) - pts.min(axis=0) + 120.0) / RASTER_RESOLUTION_M)
    out["whole_network_raster_px"] = [int(whole[0]), int(whole[1])]
    out["route_m"] = roadmap.route_length
    return out


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "--one":
        print(json.dumps(measure(argv[1])))
        return 0
    if not argv:
        print(__doc__)
        return 2
    from stage_sumo.scenarios import resolve_scenarios

    print(f"{'scenario':<40} {'net MB':>6} {'lanes':>11} {'raster px':>11} {'whole px':>11} "
          f"{'net':>6} {'geom':>6} {'raster':>6} {'geom+raster MB':>14}")
    worst = 0.0
    for source in [s for arg in argv for s in resolve_scenarios(arg)]:
        proc = subprocess.run([sys.executable, __file__, "--one", source.spec], capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"{source.label}: failed: {proc.stderr.strip().splitlines()[-1]}")
            continue
        r = json.loads(proc.stdout)
        st = r["stages_mb"]
        both = st["geometry"] + st["raster"]
        worst = max(worst, both)
        print(f"{r['scenario'][:40]:<40} {r['net_file_mb']:>6.1f} {r['lanes_kept']:>5}/{r['car_lanes_in_network']:<5} "
              f"{'x'.join(map(str, r['raster_px'])):>11} {'x'.join(map(str, r['whole_network_raster_px'])):>11} "
              f"{st['net']:>6.1f} {st['geometry']:>6.1f} {st['raster']:>6.1f} {both:>14.1f}")
    print(f"largest geometry + raster peak: {worst:.1f} MB (stage peaks above the memory before each stage)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
