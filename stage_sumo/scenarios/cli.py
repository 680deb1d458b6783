"""`stage-sumo scenarios`: generate maps of a network family, draw thumbnails, check geometry, list what exists."""

from __future__ import annotations

import argparse
from pathlib import Path

from stage_sumo.errors import UserError

EXAMPLE = """\
examples:
  stage-sumo scenarios generate --family left_turn --count 20 --seed 0 --out maps/left_turn/
  stage-sumo scenarios generate --family my_left_turn.yaml --count 5 --seed 100 --out maps/narrow/
  stage-sumo scenarios show maps/left_turn/ --count 9 --out grid.png
  stage-sumo scenarios show right_turn --count 9 --seed 0 --out grid.png      # maps 0..8 of the family
  stage-sumo scenarios check maps/left_turn/
  stage-sumo scenarios list

Every generated folder is an ordinary scenario: pass it (or the directory of them) as --scenario to
collect, drive, eval, bench or demo. `--scenario left_turn:random` draws a new map per episode instead
(map seed = episode seed); `--scenario left_turn:7` is map 7. Family files: networks/families/*.yaml.
"""


DISCOVER_EXAMPLE = """\
examples:
  stage-sumo scenarios discover city.net.xml --out maps/city/
  stage-sumo scenarios discover ingolstadt21.sumocfg --out maps/ingolstadt/ --count 20
  stage-sumo collect --driver normal --scenario maps/city/ --episodes 10 --out data/city/

Movements: unprotected left turns (no priority, or a permissive green 'g'), protected left turns, right
turns and straights from multi-lane roads, at signals and at priority junctions (not those whose light
is never green); ranked, the kinds in turn. Each folder drives one movement, for 60 s plus its longest
wait for green; DIR holds a copy of the network and its route files.
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenarios", help="generate maps of a network family, draw them, check them",
                       description=__doc__, epilog=EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    actions = p.add_subparsers(dest="action", metavar="ACTION", parser_class=type(p))
    g = actions.add_parser("generate", help="write scenario folders of a family (sources + scenario.yaml)",
                           epilog=EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    g.add_argument("--family", required=True, help="left_turn, right_turn, straight, or a family .yaml file")
    g.add_argument("--count", type=int, default=10, help="number of maps (default 10)")
    g.add_argument("--seed", type=int, default=0, help="map seed of the first map; the others follow (default 0)")
    g.add_argument("--out", required=True, help="a new (or empty) directory for the map folders")
    g.set_defaults(func=run_generate)
    s = actions.add_parser("show", help="draw a thumbnail grid of maps with the ego route (PNG)",
                           epilog=EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("maps", metavar="DIR|FAMILY", help="a directory of scenario folders, a scenario, a family "
                   "name or file (maps --seed ...), or any --scenario value")
    s.add_argument("--count", type=int, default=9, help="at most this many maps (default 9)")
    s.add_argument("--seed", type=int, default=0, help="first map seed when a family is given (default 0)")
    s.add_argument("--out", required=True, help="the PNG file to write")
    s.set_defaults(func=run_show)
    c = actions.add_parser("check", help="geometry check of maps (route, spawn, raster; for generated maps also lanes, widths, conflicts)")
    c.add_argument("maps", metavar="DIR|FAMILY", help="as for `show`")
    c.add_argument("--count", type=int, default=50, help="at most this many maps (default 50)")
    c.add_argument("--seed", type=int, default=0, help="first map seed when a family is given (default 0)")
    c.set_defaults(func=run_check)
    d = actions.add_parser("discover", help="find the turns of a network (.net.xml or .sumocfg) and write them as "
                           "ready scenario folders", epilog=DISCOVER_EXAMPLE,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    d.add_argument("net", metavar="NET", help="a SUMO .net.xml (or .net.xml.gz), or a .sumocfg (its network, route "
                   "files, additional files and begin time are used)")
    d.add_argument("--out", required=True, help="a new (or empty) directory for the scenario folders")
    d.add_argument("--count", type=int, default=12, help="at most this many scenarios, best first (default 12)")
    d.add_argument("--routes", nargs="+", metavar="FILE", help="route file(s) of background traffic (default: the "
                   ".sumocfg's; without any: a flow per conflicting stream)")
    d.set_defaults(func=run_discover)
    ls = actions.add_parser("list", help="the fixed scenarios and the network families")
    ls.set_defaults(func=run_list)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _count(value: int) -> int:
    if value < 1:
        raise UserError(f"--count must be >= 1, got {value}")
    return value


def scenarios_for(item: str, count: int, first_seed: int) -> list:
    """The maps `show` and `check` look at: a family's maps first_seed.., or what --scenario would resolve to."""
    from stage_sumo.scenarios.family import family_names
    from stage_sumo.scenarios.generate import cached_map
    from stage_sumo.scenarios.resolve import resolve_scenarios

    if first_seed < 0:
        raise UserError(f"--seed must be >= 0, got {first_seed}")
    if item in family_names() or (item.endswith((".yaml", ".yml")) and _is_family_file(item)):
        return [cached_map(item, seed) for seed in range(first_seed, first_seed + count)]
    sources = resolve_scenarios(item)
    if len(sources) == 1 and sources[0].per_episode:
        return [sources[0].scenario(seed) for seed in range(first_seed, first_seed + count)]
    return [s.scenario(first_seed) for s in sources[:count]]


def _is_family_file(item: str) -> bool:
    import yaml

    try:
        raw = yaml.safe_load(Path(item).read_text())
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(raw, dict) and "family" in raw and "parameters" in raw


def run_generate(args: argparse.Namespace) -> int:
    from stage_sumo.scenarios.generate import generate_maps

    folders = generate_maps(args.family, _count(args.count), args.seed, Path(args.out))
    print(f"wrote {len(folders)} map(s) to {args.out} ({folders[0].name} .. {folders[-1].name}); "
          f"use them with --scenario {args.out}")
    return 0


def run_show(args: argparse.Namespace) -> int:
    from stage_sumo.scenarios.show import thumbnail_grid

    out = Path(args.out)
    if out.is_dir():
        raise UserError(f"--out '{out}' is a directory; give a .png file name")
    scenarios = scenarios_for(args.maps, _count(args.count), args.seed)
    thumbnail_grid(scenarios, out)
    print(f"wrote {out} ({len(scenarios)} map(s))")
    return 0


def run_check(args: argparse.Namespace) -> int:
    from stage_sumo.scenarios.check import check_map

    scenarios = scenarios_for(args.maps, _count(args.count), args.seed)
    failed = 0
    for scenario in scenarios:
        problems = check_map(scenario)
        failed += bool(problems)
        print(f"{scenario.name:<22} {'ok' if not problems else 'FAILED: ' + '; '.join(problems)}")
    print(f"{len(scenarios) - failed} of {len(scenarios)} map(s) pass the geometry check")
    return 1 if failed else 0


def run_discover(args: argparse.Namespace) -> int:
    from stage_sumo.scenarios.discover import discover, network_files, write_discovered

    files = network_files(Path(args.net), [Path(r) for r in args.routes] if args.routes else None)
    for f in files.route_files:
        if not f.is_file():
            raise UserError(f"--routes: file '{f}' does not exist")
    movements = discover(files)
    kinds = {}
    for m in movements:
        kinds[m.label] = kinds.get(m.label, 0) + 1
    print(f"{files.net_file}: {len(movements)} candidate movement(s): "
          + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items())))
    written = write_discovered(files, movements, _count(args.count), Path(args.out))
    print(f"{'scenario':<44} {'junction':<14} {'streams':>7} {'approach m':>10}  route")
    for name, m in written:
        print(f"{name:<44} {m.junction:<14} {len(m.streams):>7} {m.approach_m:>10.0f}  {' '.join(m.route)}")
    print(f"wrote {len(written)} scenario(s) to {args.out}; use them with --scenario {args.out}")
    return 0


def run_list(args: argparse.Namespace) -> int:
    from networks import FAMILIES_DIR
    from stage_sumo.scenarios.family import family_names, load_family
    from stage_sumo.sim.scenario import list_scenarios, load_scenario

    print("fixed scenarios (networks/):")
    for name in list_scenarios():
        print(f"  {name:<12} {load_scenario(name).description}")
    print(f"network families ({FAMILIES_DIR}; use FAMILY:random or `scenarios generate`):")
    for name in family_names():
        family = load_family(name)
        print(f"  {name:<12} {family.description} ({len(family.parameters)} parameters)")
    return 0
