"""`stage-sumo drive`: the trained policy in closed loop, with the style set by the user (the knob)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from stage_sumo.checkpoints import (BUNDLED_MODEL, FIRST_EVAL_SEED, add_torch_threads_option, apply_torch_threads,
                                    load_policy_or_fail, threads_in_use)
from stage_sumo.drivers.policy import EXECUTE_HELP, EXECUTE_MODES
from stage_sumo.drivers.shield import SHIELD_HELP
from stage_sumo.errors import UserError
from stage_sumo.scenarios.resolve import SCENARIO_HELP

EXAMPLE = """\
examples:
  stage-sumo drive --style 0.8                          # window with a live style slider (headless without a display)
  stage-sumo drive --style -0.5 --scenario left_turn --episodes 5 --headless --report run.json
  stage-sumo drive --style 0 --checkpoint ckpt/best.pt --execute trajectory

the window (opened when a display is available and neither --headless nor --gui is given):
  style slider     drag or click with the mouse; → or D +0.1, ← or A -0.1, 0 or Home back to 0
                   (a change applies from the next 0.1 s step; the report records every change)
  Esc, or close    stop (episodes finished so far are printed and reported)
  view             top-down, heading up; red: the planned 1 s trajectory at the current style,
                   blue / orange: the plans at style -1 / +1
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("drive", help="drive the trained policy with a chosen style value", description=__doc__,
                       epilog=EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--style", default="0.0", help="starting style value in [-1, 1]: -1 conservative, 0 regular, "
                   "+1 aggressive (default: 0)")
    p.add_argument("--checkpoint", help="a checkpoint from `stage-sumo train` (default: the bundled model)")
    p.add_argument("--scenario", default="all", help=SCENARIO_HELP)
    p.add_argument("--episodes", type=int, default=1, help="episodes per scenario (default: 1)")
    p.add_argument("--seed", type=int, default=FIRST_EVAL_SEED, help=f"first episode seed (default: {FIRST_EVAL_SEED})")
    p.add_argument("--headless", action="store_true", help="no window; run as fast as possible")
    p.add_argument("--gui", action="store_true", help="watch in sumo-gui (TraCI) instead of the pygame window")
    p.add_argument("--report", help="write the per-episode summary and totals to this JSON file (with the style "
                   "sequence of each episode); an existing file is kept unless --overwrite")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --report file")
    p.add_argument("--execute", default="controls", choices=EXECUTE_MODES, help=EXECUTE_HELP)
    p.add_argument("--shield", action="store_true", help=SHIELD_HELP)
    p.add_argument("--realtime-factor", type=float, default=1.0, help="window speed: 2 = twice real time")
    add_torch_threads_option(p)
    p.set_defaults(func=run)


def format_row(r: dict) -> str:
    """One table line; an episode whose style was moved shows its mean style, marked `~`, and a second line."""
    def num(value, spec: str, width: int) -> str:
        return f"{'-':>{width}}" if value is None else f"{value:{width}{spec}}"

    moved = r.get("style_min") is not None and r["style_min"] != r["style_max"]
    style = f"~{r['style_mean']:+.2f}" if moved else f"{r['style']:>+6.2f}"
    stopped = {True: "yes", False: "no", None: "-"}[r["stopped_before_junction"]]
    line = (f"{r['scenario']:<16} {r['seed']:>7} {style:>6} {r['outcome']:<10} {r['route_completion']:>6.0%} "
            f"{r['mean_speed_mps']:>6.2f} {r['mean_throttle']:>6.2f} {r['brake_fraction']:>6.0%} {num(r['min_gap_m'], '.1f', 5)} "
            f"{r['lane_changes']:>3} {num(r['aggressiveness_score'], '.2f', 5)} {num(r['entry_speed'], '.1f', 5)} "
            f"{stopped:>4} {num(r['accepted_gap_s'], '.1f', 5)} {num(r['min_ttc_s'], '.1f', 5)} "
            f"{r['max_decel_caused']:>5.1f} {r['conflicts']:>4} {r['steps']:>5}")
    if moved:
        line += (f"\n{'':<16} style moved {len(r['style_sequence']) - 1} time(s): start {r['style']:+.2f}, "
                 f"mean {r['style_mean']:+.2f}, min {r['style_min']:+.2f}, max {r['style_max']:+.2f}")
    return line


HEADER = (f"{'scenario':<16} {'seed':>7} {'style':>6} {'outcome':<10} {'route':>6} {'v m/s':>6} {'thr':>6} "
          f"{'brake':>6} {'gap':>5} {'lc':>3} {'aggr':>5} {'v in':>5} {'stop':>4} {'acc s':>5} {'ttc s':>5} "
          f"{'decel':>5} {'conf':>4} {'steps':>5}")
"""Junction columns (docs/safety.md): entry speed into the first conflict area, stopped before it,
accepted gap, min TTC, the hardest braking caused (m/s²), conflicts."""


def window_hook(window, driver):
    """Per-step callback: read the window's events, hand the slider's style to the driver, draw, wait.

    It runs before the policy acts, so a slider change applies from the next step on.
    """
    def on_step(world):
        if not window.poll():
            raise KeyboardInterrupt
        driver.style = window.style
        window.render(world, driver)
        window.tick()
    return on_step


def run(args: argparse.Namespace) -> int:
    from stage_sumo.closed_loop import run_episode
    from stage_sumo.episode_metrics import aggregate, summarize
    from stage_sumo.files import write_json_atomic
    from stage_sumo.drivers.factory import POLICY_DRIVER, DriverSpec, make_driver
    from stage_sumo.drivers.policy import check_style
    from stage_sumo.scenarios import EpisodeWorlds, resolve_scenarios
    from stage_sumo.ui.display import display_available

    style = check_style(args.style)
    if args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    if not (math.isfinite(args.realtime_factor) and args.realtime_factor > 0):
        raise UserError(f"--realtime-factor must be > 0, got {args.realtime_factor}")
    sources = resolve_scenarios(args.scenario)
    if args.report and Path(args.report).is_dir():
        raise UserError(f"--report '{args.report}' is a directory; give a file name")
    if args.report and Path(args.report).exists() and not args.overwrite:
        raise UserError(f"--report '{args.report}' already exists; pass --overwrite to replace it or choose another "
                        "file")
    apply_torch_threads(args.torch_threads)
    policy = load_policy_or_fail(args.checkpoint)
    windowed = not args.headless and not args.gui
    if windowed and not display_available():
        print("stage-sumo drive: no display found, running headless")
        windowed = False

    driver = make_driver(DriverSpec(POLICY_DRIVER, checkpoint=args.checkpoint, style=style, execute=args.execute,
                                    show_extremes=windowed, shield=args.shield), policy=policy)
    window = None
    if windowed:
        from stage_sumo.ui.drive_window import DriveWindow

        window = DriveWindow(style, realtime_factor=args.realtime_factor)
    episodes = []
    worlds = EpisodeWorlds(gui=args.gui)
    print(HEADER)
    try:
        for source in sources:
            for k in range(args.episodes):
                seed = args.seed + k
                on_step = window_hook(window, driver) if window is not None else None
                trace = run_episode(worlds.get(source, seed), driver, seed, on_step=on_step)
                row = summarize(trace, style=trace.style[0] if trace.style else style)
                row["scenario"] = source.label
                if driver.shield is not None:
                    row["shield_vetoes"] = len(driver.shield.vetoes)  # steps the shield changed the action on
                if source.per_episode:
                    row["map"] = trace.scenario
                episodes.append(row)
                print(format_row(row), flush=True)
    except KeyboardInterrupt:
        if window is None or not window.closed:
            raise
    finally:
        worlds.close()
        if window is not None:
            window.close()
    summary = aggregate(episodes)
    if driver.step_times_s:
        summary["policy_step_ms"] = 1000.0 * sum(driver.step_times_s) / len(driver.step_times_s)
    if episodes:
        print(f"route completion {summary['route_completion_mean']:.1%} ± {summary['route_completion_std']:.1%}, "
              f"episodes with a conflict {summary['conflict_rate']:.0%}, "
              f"mean speed {summary['mean_speed_mps']:.2f} m/s, policy step {summary.get('policy_step_ms', 0):.2f} ms")
    if args.report:
        write_json_atomic(Path(args.report), {"checkpoint": str(args.checkpoint or BUNDLED_MODEL),
                                              "execute": args.execute, "shield": args.shield,
                                              "torch_threads": threads_in_use(),
                                              "episodes": episodes, "summary": summary})
    return 0
