"""Does the policy yield at the unprotected left turn, and does its accepted gap fall as the style rises?

    python scripts/measure_left_turn_yield.py --checkpoint CKPT --seeds 6 --first-seed 100000 --json out.json

Drives the policy (controls executed unless --execute says otherwise, z = 0) at styles -1, -0.5, 0, 0.5, 1 on the same unseen seeds of
`left_turn` and reads the world's own junction record (`World.safety.report()`, docs/safety.md):
`accepted_gap_s` (time to arrival of the nearest priority vehicle when the ego entered the conflict
area; 30 = nobody coming) and `stopped_before_junction`. An episode *yields* when the ego either stopped
before the junction or entered with no priority vehicle within `--gap-s` (4 s). Prints, per style, the
share of episodes that yielded, the outcomes, and Spearman rho(style, accepted gap) over all episodes
that entered the junction and over the contested ones (someone was coming: a gap under 30 s). In light
traffic most entries are "nobody coming" at every style, which holds the first rho near 0 for any driver;
the second is the gap a driver took when there was one to judge.

`--expert` drives the scripted driver instead, at the aggressiveness a DAgger shadow expert gets for each
style (`expert_aggressiveness`): the reference the policy imitates, on the same seeds and measure.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from stage_sumo.checkpoints import load_policy_or_fail
from stage_sumo.closed_loop import run_episode
from stage_sumo.drivers.factory import POLICY_DRIVER, DriverSpec, make_driver
from stage_sumo.drivers.shield import SHIELD_HELP
from stage_sumo.drivers.policy import EXECUTE_HELP, EXECUTE_MODES
from stage_sumo.drivers.recovery import expert_aggressiveness
from stage_sumo.drivers.scripted import ScriptedDriver
from stage_sumo.files import write_json_atomic
from stage_sumo.evaluation.metrics import spearman
from stage_sumo.sim.safety import GAP_CAP_S
from stage_sumo.sim.world import World


def _rho_style_gap(rows: list[dict]) -> float | None:
    """Spearman rho(style, accepted gap); None (JSON null) where it is undefined: fewer than 3 entries, or
    one side constant (every gap 30 s when nobody came at any style)."""
    rho = spearman([r["style"] for r in rows], [r["accepted_gap_s"] for r in rows])
    return None if math.isnan(rho) else rho


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", help="default: the bundled model")
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--first-seed", type=int, default=100_000)
    parser.add_argument("--styles", default="-1,-0.5,0,0.5,1")
    parser.add_argument("--gap-s", type=float, default=4.0)
    parser.add_argument("--execute", default="controls", choices=EXECUTE_MODES, help=EXECUTE_HELP)
    parser.add_argument("--shield", action="store_true", help=SHIELD_HELP)
    parser.add_argument("--expert", action="store_true", help="drive the scripted expert of each style instead")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    policy = None if args.expert else load_policy_or_fail(args.checkpoint)
    styles = [float(s) for s in args.styles.split(",")]
    rows = []
    with World("left_turn") as world:
        for style in styles:
            if args.expert:
                driver = ScriptedDriver(aggressiveness=expert_aggressiveness(style))
            else:
                driver = make_driver(DriverSpec(POLICY_DRIVER, style=style, execute=args.execute, shield=args.shield),
                                     policy=policy)
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                trace = run_episode(world, driver, seed)
                report = world.safety.report()
                gap = report["accepted_gap_s"]
                stopped = bool(report["stopped_before_junction"])
                rows.append({"style": style, "seed": seed, "outcome": trace.outcome,
                             "route_completion": trace.route_completion, "accepted_gap_s": gap,
                             "stopped_before_junction": stopped,
                             "yielded": stopped or (gap is not None and gap >= args.gap_s)})
    entered = [r for r in rows if r["accepted_gap_s"] is not None]
    contested = [r for r in entered if r["accepted_gap_s"] < GAP_CAP_S]
    rho, rho_contested = _rho_style_gap(entered), _rho_style_gap(contested)
    summary = {"checkpoint": "scripted expert" if args.expert else (args.checkpoint or "bundled"), "gap_s": args.gap_s,
               "shield": bool(args.shield),
               "rho_style_accepted_gap": rho, "rho_style_accepted_gap_contested": rho_contested,
               "contested_entries": len(contested), "by_style": {}}
    for style in styles:
        mine = [r for r in rows if r["style"] == style]
        gaps = [r["accepted_gap_s"] for r in mine if r["accepted_gap_s"] is not None]
        outcomes: dict[str, int] = {}
        for r in mine:
            outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
        summary["by_style"][str(style)] = {
            "yielded_share": float(np.mean([r["yielded"] for r in mine])),
            "stopped_share": float(np.mean([r["stopped_before_junction"] for r in mine])),
            "median_accepted_gap_s": float(np.median(gaps)) if gaps else None,
            "acr_pct": float(np.mean([r["route_completion"] for r in mine]) * 100), "outcomes": outcomes}
        s = summary["by_style"][str(style)]
        print(f"style {style:+.1f}: yielded {100 * s['yielded_share']:5.1f} %  stopped {100 * s['stopped_share']:5.1f} %  "
              f"median gap {s['median_accepted_gap_s']}  ACR {s['acr_pct']:5.1f} %  {outcomes}")
    print(f"Spearman rho(style, accepted gap) = {rho}; over the {len(contested)} contested entries = {rho_contested}")
    if args.json:
        write_json_atomic(args.json, {"summary": summary, "episodes": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
