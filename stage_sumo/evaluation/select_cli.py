"""`stage-sumo select CKPT_DIR`: choose best.pt by driving the training run's snapshots in closed loop."""

from __future__ import annotations

import argparse
from pathlib import Path

from stage_sumo.errors import UserError

EXAMPLE = """\
examples:
  stage-sumo select runs/stage_cpu                       # all scenarios, styles -1,0,1, 2 validation seeds
  stage-sumo select runs/stage_cpu --seeds 3 --styles=-1,-0.5,0,0.5,1 --workers 2

Candidates: CKPT_DIR/snapshots/step_*.pt (written at every validation pass) and last.pt. Each is
driven on the same validation seeds (disjoint from the training data's seeds and from the seeds
`stage-sumo eval` uses); the highest strict Average Completion Rate wins (ties: the worse
scenario, then the later step; with --min-rho R, among the candidates whose Spearman rho(style,
rule aggressiveness) is >= R in every scenario) and is copied to CKPT_DIR/best.pt;
CKPT_DIR/selection.json has every candidate's numbers, rho per scenario included. Episodes are
cached in CKPT_DIR/selection_cache (reruns resume).
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("select", help="choose best.pt by closed-loop driving on validation seeds",
                       description=__doc__, epilog=EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("ckpt_dir", metavar="CKPT_DIR", help="a `stage-sumo train --out` directory")
    p.add_argument("--scenario", default="all", help="scenarios (comma-separated names or folders; default all)")
    p.add_argument("--styles", default="-1,0,1", help="styles each candidate drives at (default -1,0,1)")
    p.add_argument("--seeds", type=int, default=2, help="validation seeds per scenario and style (default 2)")
    p.add_argument("--first-seed", type=int, default=None, metavar="S",
                   help="first validation seed (default 60000); the eval block and the training data's seeds are "
                        "skipped whatever it is")
    p.add_argument("--workers", type=int, default=1, help="processes (one SUMO each; default 1)")
    p.add_argument("--candidates", type=int, default=None, metavar="N",
                   help="only the N most recent snapshots (default: all)")
    p.add_argument("--max-steps", type=int, default=None, help="cap episode length (quick runs)")
    p.add_argument("--min-rho", type=float, default=None, metavar="R",
                   help="keep the knob: choose among the candidates whose Spearman rho(style, rule aggressiveness) "
                        "is >= R in every scenario (all of them if none is; needs two styles or more)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def _styles(text: str) -> tuple[float, ...]:
    try:
        styles = tuple(float(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise UserError(f"--styles must be comma-separated numbers in [-1, 1], got {text!r}") from None
    if not styles or any(not -1.0 <= s <= 1.0 for s in styles):
        raise UserError(f"--styles must be comma-separated numbers in [-1, 1], got {text!r}")
    return styles


def run(args) -> int:
    from stage_sumo.evaluation.pipeline import resolve_scenarios
    from stage_sumo.collect.format import SEED_RANGE
    from stage_sumo.evaluation.selection import VALIDATION_FIRST_SEED, SelectionConfig, select_best, training_seeds

    ckpt_dir = Path(args.ckpt_dir)
    if not ckpt_dir.is_dir():
        raise UserError(f"checkpoint directory '{ckpt_dir}' does not exist")
    if args.seeds < 1 or args.workers < 1 or (args.candidates is not None and args.candidates < 1):
        raise UserError("--seeds, --workers and --candidates must be >= 1")
    if args.first_seed is not None and not 0 <= args.first_seed < SEED_RANGE:
        raise UserError(f"--first-seed must be in [0, {SEED_RANGE}), got {args.first_seed}")
    styles = _styles(args.styles)
    if args.min_rho is not None and (not -1.0 <= args.min_rho <= 1.0 or len(set(styles)) < 2):
        raise UserError(f"--min-rho must be in [-1, 1] and needs two --styles or more, got {args.min_rho} with "
                        f"--styles={args.styles}")
    scenarios = tuple(ref.spec for ref in resolve_scenarios(args.scenario))
    config = SelectionConfig(scenarios=scenarios, styles=styles, seeds_per_scenario=args.seeds, min_rho=args.min_rho,
                             workers=args.workers, max_steps=args.max_steps, latest_candidates=args.candidates,
                             excluded_seeds=frozenset(training_seeds(ckpt_dir)),
                             first_seed=VALIDATION_FIRST_SEED if args.first_seed is None else args.first_seed)
    report = select_best(ckpt_dir, config, progress=not args.no_progress)
    for row in sorted(report["candidates"], key=lambda r: r["step"]):
        mark = "*" if row["checkpoint"] == report["best"]["checkpoint"] else " "
        scen = "  ".join(f"{k} {v:5.1f}" for k, v in row["by_scenario_pct"].items())
        rhos = [v for v in row["rho_by_scenario"].values() if v is not None]
        rho = f"   min rho {min(rhos):+.2f}" if rhos else ""
        print(f"{mark} step {row['step']:6d}  ACR {row['acr_pct']:5.1f} %   {scen}{rho}")
    print(f"best.pt <- {report['best']['checkpoint']} (step {report['best']['step']}); details: "
          f"{ckpt_dir / 'selection.json'}")
    return 0
