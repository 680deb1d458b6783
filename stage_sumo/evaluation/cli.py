"""`stage-sumo eval`: the paper's three experiments and its comparison table, measured on this simulator."""

from __future__ import annotations

import argparse
import shlex

from stage_sumo.checkpoints import add_torch_threads_option
from stage_sumo.drivers.policy import EXECUTE_HELP, EXECUTE_MODES
from stage_sumo.drivers.shield import SHIELD_HELP
from stage_sumo.errors import UserError

EXAMPLE = """\
examples:
  stage-sumo eval --checkpoint ckpt/best.pt --out report/                        # STAGE + the scripted expert
  stage-sumo eval --train-baselines --data data/ --pairs pairs/pairs.parquet --out baselines/
  stage-sumo eval --baselines baselines/ --variants stage,bc,cvae,cvae-discrete,bc-pref --out report/ --workers 2
  stage-sumo eval --train-baselines --data data/ --pairs pairs/pairs.parquet --out baselines/ --variants bc,gail
  stage-sumo eval --baselines baselines/ --variants bc,gail --out report/       # GAIL from baselines/gail/last.pt
  stage-sumo eval --checkpoint ckpt/best.pt --seeds 2 --styles -1 0 1 --scenario left_turn --max-steps 200 --out quick/

writes REPORT_DIR/report.md (the headline table and every experiment), results.json (all numbers),
episodes.jsonl (one line per episode) and PNG figures. An interrupted run resumes: finished episodes
are cached in .REPORT_DIR.partial/ beside it until the report is complete.
"""


def _floats(values: list[str] | None, what: str) -> tuple[float, ...] | None:
    """`-1 -0.5 0` or `-1,-0.5,0` (or both mixed) -> floats."""
    if values is None:
        return None
    items = [p for v in values for p in v.split(",") if p.strip()]
    try:
        return tuple(float(p) for p in items)
    except ValueError:
        raise UserError(f"{what} must be numbers, got {' '.join(values)!r}") from None


def _names(value: str | None) -> list[str] | None:
    return None if value is None else [p.strip() for p in value.split(",") if p.strip()]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate STAGE against its baselines (the paper's experiments and table)",
                       description=__doc__, epilog=EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", help="the STAGE checkpoint (default: the bundled model)")
    p.add_argument("--baselines", metavar="DIR", help="a directory of DIR/<variant>/best.pt (or last.pt), as "
                   "--train-baselines writes it")
    p.add_argument("--variants", metavar="LIST", help="comma-separated variants to train (--train-baselines, "
                   "default all five offline ones; name 'gail' too to train it online) or to read from --baselines "
                   "(default bc,cvae,cvae-discrete,bc-pref; name 'stage' too to take STAGE from DIR/stage instead "
                   "of --checkpoint, 'gail' for DIR/gail)")
    p.add_argument("--out", required=True, metavar="DIR", help="the report directory (with --train-baselines: "
                   "the baselines directory)")
    p.add_argument("--seeds", type=int, default=20, help="episodes per scenario and style (default: 20)")
    p.add_argument("--first-seed", type=int, default=None, help="first evaluation seed (default: 100000); "
                   "a seed any checkpoint was trained or validated on is refused")
    p.add_argument("--styles", nargs="+", metavar="S", help="style values of the sweep (default: -1 -0.5 0 0.5 1; "
                   "space- or comma-separated)")
    p.add_argument("--aggressiveness", nargs="+", metavar="A", help="scripted aggressiveness values for the "
                   "encoder test (default: 0 0.15 0.5 0.85 1; the presets are always added)")
    p.add_argument("--imitation-episodes", type=int, default=3, help="held-out mixed scripted episodes per "
                   "scenario for the imitation test (default: 3)")
    p.add_argument("--scenario", default="all", help="left_turn, right_turn, straight, a folder, a comma-separated "
                   "list, or all (default: all)")
    p.add_argument("--workers", type=int, default=1, help="processes, one SUMO each (results do not depend on it)")
    p.add_argument("--ray", nargs="?", const="auto", metavar="ADDRESS",
                   help="run the episodes on a Ray cluster: the running one (`ray start`; default), HOST:PORT, or "
                        "'local'; checkpoints must be at the same path on every node; needs the [ray] extra")
    p.add_argument("--execute", default="controls", choices=EXECUTE_MODES, help=EXECUTE_HELP)
    p.add_argument("--shield", action="store_true", help=SHIELD_HELP + " (every policy; a report of its own)")
    add_torch_threads_option(p)
    p.add_argument("--max-steps", type=int, metavar="N", help="cap on episode length in steps (quick runs); "
                   "with --train-baselines: optimiser steps per variant (default: the config's)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing report (or, with "
                   "--train-baselines, retrain existing variants)")
    p.add_argument("--fresh", action="store_true", help="discard episodes cached by an interrupted run")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    g = p.add_argument_group("training the baselines (--train-baselines)")
    g.add_argument("--train-baselines", action="store_true", help="train every variant on the same data, "
                   "config, budget and seed into OUT/<variant>/ (finished variants are skipped, partial ones resumed)")
    g.add_argument("--data", metavar="DATA_DIR", help="the episode dataset (`stage-sumo collect`)")
    g.add_argument("--pairs", metavar="PAIRS", help="pairs.parquet of `stage-sumo score` (scores.parquet beside it)")
    g.add_argument("--config", metavar="PRESET|FILE", help="trainer config for every variant (default: cpu)")
    g.add_argument("--seed", type=int, help="training seed for every variant (default: the config's)")
    g.add_argument("--gail-env-steps", type=int, metavar="N", help="simulator steps of GAIL when 'gail' is in "
                   "--variants (default 40000; see `stage-sumo gail`)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.train_baselines:
        return _train(args)
    return _evaluate(args)


def _train(args: argparse.Namespace) -> int:
    from stage_sumo.evaluation.baselines import train_baselines

    if not args.data or not args.pairs:
        raise UserError("--train-baselines needs --data DATA_DIR and --pairs PAIRS")
    for flag in ("checkpoint", "baselines"):
        if getattr(args, flag):
            raise UserError(f"--{flag} is for evaluation; --train-baselines trains into --out")
    if args.max_steps is not None and args.max_steps < 1:
        raise UserError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.gail_env_steps is not None and args.gail_env_steps < 1:
        raise UserError(f"--gail-env-steps must be >= 1, got {args.gail_env_steps}")
    manifest = train_baselines(args.data, args.pairs, args.out, args.config, args.max_steps, args.seed,
                               _names(args.variants), overwrite=args.overwrite, progress=not args.no_progress,
                               gail_env_steps=args.gail_env_steps)
    print(f"baselines in {args.out}: {', '.join(manifest['variants'])}; evaluate with "
          f"`stage-sumo eval --baselines {args.out} --variants {','.join(manifest['variants'])} --out REPORT_DIR`")
    return 0


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces this run (for the report), rebuilt from the parsed options."""
    parts = ["stage-sumo", "eval"]
    for flag in ("checkpoint", "baselines", "variants", "out", "seeds", "first_seed", "imitation_episodes",
                 "scenario", "workers", "ray", "torch_threads", "execute", "max_steps"):
        value = getattr(args, flag)
        if value is not None:
            parts += [f"--{flag.replace('_', '-')}", str(value)]
    for flag in ("styles", "aggressiveness"):
        if getattr(args, flag):
            parts += [f"--{flag}", *getattr(args, flag)]
    if args.shield:
        parts.append("--shield")
    return " ".join(shlex.quote(p) for p in parts)


def _evaluate(args: argparse.Namespace) -> int:
    from stage_sumo.evaluation.config import DEFAULT_AGGRESSIVENESS, DEFAULT_STYLES, EvalConfig
    from stage_sumo.evaluation.methods import resolve_methods
    from stage_sumo.evaluation.pipeline import evaluate, resolve_scenarios

    for flag in ("data", "pairs", "config", "seed", "gail_env_steps"):
        if getattr(args, flag) is not None:
            raise UserError(f"--{flag} is only for --train-baselines")
    options = {"seeds": args.seeds, "styles": _floats(args.styles, "--styles") or DEFAULT_STYLES,
               "aggressiveness": _floats(args.aggressiveness, "--aggressiveness") or DEFAULT_AGGRESSIVENESS,
               "imitation_episodes": args.imitation_episodes, "execute": args.execute, "shield": args.shield,
               "max_steps": args.max_steps,
               "workers": args.workers, "ray_address": args.ray, "torch_threads": args.torch_threads}
    if args.ray is not None:
        from stage_sumo.parallel import require_ray

        if args.workers > 1:
            raise UserError("--ray and --workers exclude each other: on Ray the cluster's CPUs set the parallelism")
        require_ray()
    if args.first_seed is not None:
        options["first_seed"] = args.first_seed
    scenarios = resolve_scenarios(args.scenario)
    try:
        config = EvalConfig(scenarios=tuple(s.spec for s in scenarios), **options)
    except ValueError as err:
        raise UserError(str(err)) from None
    if config.backend.parallel and not config.backend.uses_ray:
        from stage_sumo.evaluation.jobs import WORKER_MODULES
        from stage_sumo.parallel import start_worker_server

        start_worker_server(WORKER_MODULES)  # its imports overlap the checkpoints' loading below
    methods = resolve_methods(args.checkpoint, args.baselines, _names(args.variants))
    if config.ray_address is not None:
        from stage_sumo.parallel import connect_ray

        connect_ray(config.ray_address)  # an unreachable cluster is reported before --out is touched
    command = _command(args)
    out = evaluate(config, methods, scenarios, args.out, overwrite=args.overwrite, fresh=args.fresh,
                   progress=not args.no_progress, command=command)
    import json

    results = json.loads((out / "results.json").read_text())
    print(f"report: {out / 'report.md'}")
    for row in results["table"]:
        if row["status"] == "measured":
            marks = {True: "yes", False: "no", None: "-"}
            print(f"  {row['label']:<34} controllable {marks[row['controllability']]:<3} continuous "
                  f"{marks[row['continuity']]:<3} ACR strict {row['completion_mean_pct']:.1f} % "
                  f"(±{row['completion_std_pct']:.1f}), lenient {row['lenient_mean_pct']:.1f} % "
                  f"(±{row['lenient_std_pct']:.1f}), conflicts in {row['conflict_pct']:.0f} % of episodes")
    return 0
