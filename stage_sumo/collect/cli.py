"""`stage-sumo collect`: record episodes of a scripted or human driver into an episode dataset.

Every input is checked before anything is written, and every problem is one
line naming the culprit (exit code 2), so a typo never leaves a half-made
dataset directory behind.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

from stage_sumo.collect.runner import CollectConfig, collect
from stage_sumo.collect.store import existing_observation_spec, same_observations
from stage_sumo.drivers.factory import (EXPERTS, HUMAN_DRIVERS, POLICY_DRIVER, SCRIPTED_DRIVERS, check_driver_name,
                                        make_driver)
from stage_sumo.drivers.recovery import ActionNoiseConfig, TakeoverConfig
from stage_sumo.drivers.style import PRESET_AGGRESSIVENESS
from stage_sumo.errors import UserError
from stage_sumo.observations import ObservationConfig, observation_config_for, observation_spec
from stage_sumo.parallel import connect_ray, require_ray
from stage_sumo.scenarios.resolve import SCENARIO_HELP
from stage_sumo.sim.world import WorldConfig

DRIVERS = (*SCRIPTED_DRIVERS, *HUMAN_DRIVERS, POLICY_DRIVER)
DEFAULT_OUT_ROOT = Path("data")
"""Without --out, a driver's episodes go to data/<driver> (relative to the current directory)."""

EXAMPLE = """\
examples:
  stage-sumo collect --driver mixed --scenario all --episodes 60 --seed 0 --out data/
  stage-sumo collect --driver aggressive                      # 10 episodes per scenario into data/aggressive
  stage-sumo collect --driver aggressive --scenario left_turn --episodes 20 --out data/ --workers 2
  stage-sumo collect --driver mixed --scenario all --episodes 600 --out data/ --ray          # on a Ray cluster
  stage-sumo collect --driver normal --aggressiveness 0.3 --scenario straight --episodes 5 --out data_a03/
  stage-sumo collect --driver mixed --scenario left_turn:random --episodes 100 --out data/   # a new map per episode
  stage-sumo collect --driver aggressive --scenario all --episodes 20 --out data/ --conflicts record
  stage-sumo collect --driver keyboard --scenario right_turn --episodes 3 --out human/    # a window opens
  stage-sumo collect --driver wheel --wheel-profile my_wheel.yaml --scenario all --episodes 2 --out human/
  stage-sumo collect --driver mixed --noise 0.1 --noise-steer 0.05 --noise-correlation-s 0.5 --seed 1 --out data/
  stage-sumo collect --driver policy --checkpoint ckpt/best.pt --expert mixed --seed 2 --episodes 20 --out data/

Recovery data (docs/collect.md): --noise perturbs the controls a scripted driver executes while each row
keeps its clean action as the label (DART); --driver policy lets a trained policy drive at a style drawn
per episode over [-1, 1] while a scripted expert in the shadow labels every state it reaches (DAgger) and
takes over when the policy drifts (--takeover-offset-m, --takeover-heading-rad). Column executed_action
says which action moved the car.

Episode i of a scenario gets a seed derived from (--seed, scenario, i), the same for every driver, so
drivers meet the same traffic. Re-running the same command resumes: finished episodes are skipped.
Several drivers may share one --out; --overwrite deletes the dataset in --out first. Episode ids keep the
preset's name with --aggressiveness, so collect different values into different --out directories.
Details: the README, sections "Collecting data" and "File formats".
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("collect", help="record driving episodes (scripted or human) into a dataset",
                       description=__doc__, epilog=EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--driver", required=True, metavar="DRIVER",
                   help=f"one of {', '.join(DRIVERS)} (presets: " +
                        ", ".join(f"{k} {v}" for k, v in PRESET_AGGRESSIVENESS.items()) + "; mixed: uniform per episode)")
    p.add_argument("--aggressiveness", metavar="X", help="scripted presets only: use this aggressiveness in [0, 1]")
    p.add_argument("--scenario", default="all", metavar="NAME", help=SCENARIO_HELP)
    p.add_argument("--episodes", default="10", metavar="N", help="episodes per scenario (default 10)")
    p.add_argument("--seed", default="0", metavar="S", help="base seed of the episode seeds (default 0)")
    p.add_argument("--out", metavar="DIR", help=f"dataset directory (created; resumed if it exists; default: "
                   f"{DEFAULT_OUT_ROOT}/DRIVER, e.g. {DEFAULT_OUT_ROOT}/aggressive)")
    p.add_argument("--workers", default="1", metavar="K", help="parallel processes, one SUMO each (default 1)")
    p.add_argument("--ray", nargs="?", const="auto", metavar="ADDRESS",
                   help="run the episodes on a Ray cluster: the running one (`ray start`; default), HOST:PORT, "
                        "or 'local' (a cluster on this machine for this run); needs the [ray] extra")
    p.add_argument("--gui", action="store_true", help="watch in sumo-gui through TraCI (one worker)")
    p.add_argument("--overwrite", action="store_true", help="delete the dataset in --out before collecting")
    p.add_argument("--realtime-factor", default="1.0", metavar="F",
                   help="human drivers: 1 = real time at 10 Hz, 0.5 = half speed, 2 = double, 0 = no waiting (default 1)")
    p.add_argument("--wheel-profile", metavar="YAML", help="wheel driver: axis mapping (default: Logitech G923)")
    p.add_argument("--joystick", default="0", metavar="N", help="wheel driver: joystick index (default 0)")
    p.add_argument("--noise", metavar="SIGMA",
                   help="scripted drivers: add N(0, SIGMA) to the executed steer, throttle and brake; labels stay clean")
    for channel in ("steer", "throttle", "brake"):
        p.add_argument(f"--noise-{channel}", metavar="SIGMA", help=f"noise on the executed {channel} only (overrides --noise)")
    p.add_argument("--noise-correlation-s", default="0", metavar="T",
                   help="time constant of the noise (Ornstein-Uhlenbeck, stationary std SIGMA); 0 = white (default)")
    p.add_argument("--checkpoint", metavar="CKPT", help="--driver policy: the policy that drives (default: the bundled model)")
    p.add_argument("--expert", default="mixed", metavar="EXPERT",
                   help="--driver policy: the shadow expert, mixed (aggressiveness from the episode's style, "
                        "default) or a preset (" + ", ".join(PRESET_AGGRESSIVENESS) + ")")
    p.add_argument("--takeover-offset-m", default=str(TakeoverConfig.max_lane_offset_m), metavar="M",
                   help=f"--driver policy: the expert takes over beyond this lane offset (default {TakeoverConfig.max_lane_offset_m})")
    p.add_argument("--takeover-heading-rad", default=str(TakeoverConfig.max_heading_error_rad), metavar="RAD",
                   help=f"--driver policy: ...or this heading error (default {TakeoverConfig.max_heading_error_rad})")
    p.add_argument("--observations-like", metavar="CKPT",
                   help="record the observations CKPT was trained on (its observation spec): e.g. a DAgger round for "
                        "a model of an earlier spec in a new folder (default: the current spec; a dataset that exists "
                        "goes on in its own)")
    p.add_argument("--history-range-m", metavar="M",
                   help="the history holds the nearest vehicles within M metres (default: 150, the world's view; "
                        "with --observations-like, that checkpoint's: 100 for specs before version 4), e.g. "
                        "--observations-like CKPT --history-range-m 150 for a warm start of CKPT that sees as far "
                        "as the scripted expert")
    p.add_argument("--conflicts", choices=("end", "record"), default=None,
                   help="a conflict (docs/safety.md) ends the episode (end) or is only recorded in the data (record); "
                        "default: each scenario's safety.conflict_ends_episode (end unless it says otherwise)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    p.error = lambda message: _usage_error(p, message)


def _usage_error(parser: argparse.ArgumentParser, message: str):
    print(f"{parser.prog}: error: {message} (see --help)", file=sys.stderr)
    sys.exit(2)


def _int(value: str, name: str, low: int) -> int:
    try:
        number = int(str(value))
    except ValueError:
        raise UserError(f"{name} must be an integer, got {value!r}") from None
    if number < low:
        raise UserError(f"{name} must be >= {low}, got {number}")
    return number


def _float(value: str, name: str) -> float:
    try:
        number = float(str(value))
    except ValueError:
        raise UserError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise UserError(f"{name} must be a finite number, got {value!r}")
    return number


def config_from_args(args) -> CollectConfig:
    """Validate every argument (no side effects) into a CollectConfig."""
    from stage_sumo.scenarios import resolve_scenarios

    driver = check_driver_name(args.driver, DRIVERS)
    aggressiveness = None
    if args.aggressiveness is not None:
        if driver not in PRESET_AGGRESSIVENESS and not (driver == POLICY_DRIVER and args.expert != "mixed"):
            raise UserError(f"--aggressiveness applies to the scripted presets ({', '.join(PRESET_AGGRESSIVENESS)}), "
                            f"not to '{driver}'")
        aggressiveness = _float(args.aggressiveness, "--aggressiveness")
        if not 0.0 <= aggressiveness <= 1.0:
            raise UserError(f"--aggressiveness must be in [0, 1], got {args.aggressiveness}")
    resolved = resolve_scenarios(args.scenario)  # one-line UserError for unknown names or bad family files
    scenarios = tuple(s.label for s in resolved)
    # Workers (Ray: on other machines, in other directories) resolve the specs again: folders are absolute
    # paths, and a family's maps are generated wherever they are needed (the same bytes from the same seed).
    sources = tuple(s.spec for s in resolved)
    episodes = _int(args.episodes, "--episodes", 1)
    seed = _int(args.seed, "--seed", 0)
    workers = _int(args.workers, "--workers", 1)
    realtime = _float(args.realtime_factor, "--realtime-factor")
    if realtime < 0:
        raise UserError(f"--realtime-factor must be >= 0 (0 = as fast as possible), got {args.realtime_factor}")
    joystick = _int(args.joystick, "--joystick", 0)
    human = driver in HUMAN_DRIVERS
    if workers > 1 and (human or args.gui):
        raise UserError("--workers > 1 works for scripted drivers without --gui (one person, one window)")
    if args.ray is not None:
        if human or args.gui:
            raise UserError("--ray works for scripted drivers without --gui (one person, one window)")
        if workers > 1:
            raise UserError("--ray and --workers exclude each other: on Ray the cluster's CPUs set the parallelism")
        require_ray()  # one line on how to install it, before anything is written
    if args.wheel_profile and driver != "wheel":
        raise UserError("--wheel-profile applies to --driver wheel")
    noise = _noise_config(args)
    if noise.active and driver not in SCRIPTED_DRIVERS:
        raise UserError(f"--noise applies to the scripted drivers ({', '.join(SCRIPTED_DRIVERS)}), not to '{driver}'")
    if driver != POLICY_DRIVER and (args.checkpoint or args.expert != "mixed"):
        raise UserError("--checkpoint and --expert apply to --driver policy")
    if args.expert not in EXPERTS:
        raise UserError(f"unknown --expert '{args.expert}' (choose one of: {', '.join(EXPERTS)})")
    if args.checkpoint and not Path(args.checkpoint).is_file():
        raise UserError(f"--checkpoint '{args.checkpoint}' does not exist")
    takeover = TakeoverConfig(max_lane_offset_m=_positive(args.takeover_offset_m, "--takeover-offset-m"),
                              max_heading_error_rad=_positive(args.takeover_heading_rad, "--takeover-heading-rad"))
    out = Path(args.out) if args.out else DEFAULT_OUT_ROOT / driver
    observation = _requested_observations(args.observations_like, args.history_range_m, out, args.overwrite)
    return CollectConfig(driver=driver, scenarios=scenarios, scenario_sources=sources, episodes=episodes, seed=seed, out=out,
                         observation=observation,
                         aggressiveness=aggressiveness, workers=workers, ray_address=args.ray, gui=args.gui, overwrite=args.overwrite,
                         progress=not args.no_progress, realtime_factor=realtime,
                         wheel_profile=Path(args.wheel_profile) if args.wheel_profile else None,
                         joystick_index=joystick,
                         world=WorldConfig(conflict_ends_episode=None if args.conflicts is None
                                           else args.conflicts == "end"),
                         noise=noise, checkpoint=Path(args.checkpoint) if args.checkpoint else None, expert=args.expert,
                         takeover=takeover)

def _requested_observations(checkpoint: str | None, history_range_m: str | None, out: Path,
                            overwrite: bool) -> ObservationConfig:
    """The ObservationConfig that `--observations-like CKPT` and `--history-range-m M` ask for (neither: the
    current default).

    A dataset already in `out` keeps its spec (episodes of one dataset share their shapes and history
    range); asking for another one there is an error naming the flags, rather than a silent switch.
    """
    if checkpoint is None and history_range_m is None:
        return ObservationConfig()
    asked = []
    observation = ObservationConfig()
    if checkpoint is not None:
        from stage_sumo.checkpoints import load_policy_or_fail

        if not Path(checkpoint).is_file():
            raise UserError(f"--observations-like '{checkpoint}' does not exist")
        observation = observation_config_for(load_policy_or_fail(checkpoint).observation_spec, owner=str(checkpoint))
        asked.append(f"--observations-like {checkpoint}")
    if history_range_m is not None:
        range_m = _positive(history_range_m, "--history-range-m")
        observation = dataclasses.replace(observation, history_range_m=range_m)
        asked.append(f"--history-range-m {range_m:g}")
    existing = None if overwrite else existing_observation_spec(out)
    if existing is not None and not same_observations(existing, observation_spec(observation)):
        raise UserError(f"{' '.join(asked)}: {out} holds a dataset of another observation spec or history range; "
                        "use another --out (or --overwrite)")
    return observation


def _positive(value: str, name: str) -> float:
    number = _float(value, name)
    if number <= 0:
        raise UserError(f"{name} must be > 0, got {value}")
    return number


def _noise_config(args) -> ActionNoiseConfig:
    """--noise sets every channel, --noise-<channel> overrides one; all must be >= 0."""
    base = 0.0 if args.noise is None else _float(args.noise, "--noise")
    sigmas = {}
    for channel in ("steer", "throttle", "brake"):
        given = getattr(args, f"noise_{channel}")
        name = f"--noise-{channel}" if given is not None else "--noise"
        sigma = _float(given, name) if given is not None else base
        if sigma < 0:
            raise UserError(f"{name} must be >= 0, got {sigma}")
        sigmas[f"{channel}_sigma"] = sigma
    correlation = _float(args.noise_correlation_s, "--noise-correlation-s")
    if correlation < 0:
        raise UserError(f"--noise-correlation-s must be >= 0, got {args.noise_correlation_s}")
    return ActionNoiseConfig(correlation_s=correlation, **sigmas)


def run(args) -> int:
    from stage_sumo.collect.store import check_output_dir

    config = config_from_args(args)
    if config.gui:
        from stage_sumo.ui.display import display_available

        if not display_available():
            raise UserError("--gui opens sumo-gui, which needs a display (DISPLAY/WAYLAND_DISPLAY is not set)")
    driver = make_driver(config.driver_spec) if config.human else None  # checks display, profile, joystick
    try:
        check_output_dir(config.out)
        if config.ray_address is not None:
            connect_ray(config.ray_address)  # an unreachable cluster is reported before --out is touched
        result = collect(config, driver=driver)
    finally:
        if driver is not None:
            driver.close()
    done = len(result.collected)
    note = " (stopped in the window)" if result.stopped_by_user else ""
    print(f"collected {done} episode(s){note}, skipped {result.skipped} finished; dataset: {config.out} "
          f"({len(result.entries)} episodes)")
    print(result.summary())
    return 0

