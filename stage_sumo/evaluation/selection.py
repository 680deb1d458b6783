"""Closed-loop model selection: the checkpoint kept as best.pt is the one that drives best.

Validation loss measures one-step imitation on recorded states; whether a policy stays on the
road, yields and completes its route depends on the states it reaches itself. `stage-sumo select
CKPT_DIR` drives every snapshot the trainer kept (`snapshots/step_*.pt`, plus last.pt) on
*validation* seeds at a few styles, scores each by its Average Completion Rate (pluggable:
`completion` maps one episode summary to the fraction counted as safely completed), and copies
the winner to best.pt (atomically), with `selection.json` beside it.

Seeds: training data are collected with hashed six-digit seeds (collect.format.episode_seed),
evaluation uses FIRST_EVAL_SEED (100000) onwards. Validation seeds start at
VALIDATION_FIRST_SEED and skip every seed of the training dataset's manifest and every seed
an evaluation of up to EVAL_SEED_RESERVE episodes would use, so the three sets are disjoint.
"""

from __future__ import annotations

import hashlib
import math
import shutil
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from stage_sumo.checkpoints import FIRST_EVAL_SEED
from stage_sumo.errors import UserError
from stage_sumo.evaluation.metrics import spearman

VALIDATION_FIRST_SEED = 60_000
EVAL_SEED_RESERVE = 1_000
"""Seeds FIRST_EVAL_SEED ... FIRST_EVAL_SEED + 999 are kept for `stage-sumo eval`."""
SELECTION_FILE = "selection.json"


def lenient_completion(summary: dict) -> float:
    """The paper's measure: the route fraction driven before the episode ended, whatever ended it."""
    return float(summary["route_completion"])


def strict_completion(summary: dict) -> float:
    """Strict per-episode completion: 1 for an episode that ended `completed`; one that ended in a
    failure (`sim.world.FAILURE_OUTCOMES`: collision, off_road, off_route and the safety outcomes
    `conflict` / `wrong_way`, which end the episode where they happen) or a timeout keeps the route
    fraction driven before it ended, i.e. the safely driven mileage (docs/safety.md)."""
    return 1.0 if summary.get("outcome") == "completed" else float(summary["route_completion"])


@dataclass(frozen=True)
class SelectionConfig:
    """What the candidates are driven on: scenarios x styles x seeds, same for every candidate."""

    scenarios: tuple[str, ...]
    styles: tuple[float, ...] = (-1.0, 0.0, 1.0)
    seeds_per_scenario: int = 2
    workers: int = 1
    max_steps: int | None = None
    excluded_seeds: frozenset[int] = frozenset()
    latest_candidates: int | None = None
    """Only the N most recent snapshots (early ones are under-trained; each costs episodes)."""
    first_seed: int = VALIDATION_FIRST_SEED
    """Where the validation seeds start. A block that many selections have chosen among flatters their winner
    (the bundled model: 97.0 % on 60000-60005, which chose it, 95.5 % on a fresh block): compare rounds of
    selection on a block none of them was chosen on."""
    min_rho: float | None = None
    """Keep the knob: a candidate whose Spearman ρ(style, rule aggressiveness) on the validation episodes falls under
    this in any scenario is chosen only when no candidate keeps it (`pick_best`). None: completion alone. Why: a
    3,000-step warm start drove safer by driving styles −1 … 0 alike on the straight roads (validation ρ 0.88 there
    against 0.97; docs/results/issue11, eleventh session); ranked by completion alone it would have won. Needs at
    least two styles."""

    def seed_list(self) -> list[int]:
        reserved = set(range(FIRST_EVAL_SEED, FIRST_EVAL_SEED + EVAL_SEED_RESERVE)) | set(self.excluded_seeds)
        seeds, seed = [], self.first_seed
        while len(seeds) < self.seeds_per_scenario:
            if seed not in reserved:
                seeds.append(seed)
            seed += 1
        return seeds


def candidate_checkpoints(ckpt_dir: Path, latest: int | None = None) -> list[Path]:
    """Every snapshot the trainer kept (or the `latest` N), and last.pt when no snapshot has its step."""
    snapshots = sorted((ckpt_dir / "snapshots").glob("step_*.pt"))
    last = ckpt_dir / "last.pt"
    if last.is_file():
        last_step = _step_of(last)
        if not any(_step_of(s) == last_step for s in snapshots):
            snapshots.append(last)
    return snapshots[-latest:] if latest else snapshots


def _step_of(path: Path) -> int:
    from training.checkpoint import load_checkpoint

    return int(load_checkpoint(path)["training_state"]["step"])


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def closed_loop_scores(candidates: list[Path], config: SelectionConfig, cache_dir: Path,
                       completion: Callable[[dict], float] = strict_completion,
                       progress: bool = True) -> list[dict]:
    """Drive every candidate on the same episodes; one row per candidate with its ACR and details."""
    from stage_sumo.evaluation.jobs import EpisodeJob
    from stage_sumo.evaluation.pipeline import resolve_scenarios
    from stage_sumo.evaluation.runner import ResultCache, run_jobs
    from stage_sumo.parallel import Backend
    from training.inference import load_policy

    scenarios = resolve_scenarios(",".join(config.scenarios))
    seeds = config.seed_list()
    jobs_by_candidate: dict[Path, list[EpisodeJob]] = {}
    for path in candidates:
        variant = load_policy(path).variant
        digest = _sha256(path)
        jobs_by_candidate[path] = [
            EpisodeJob(tag="select", method=variant, scenario=ref.spec, seed=seed, checkpoint=str(path),
                       checkpoint_sha256=digest, style=float(style), max_steps=config.max_steps,
                       scenario_sha256=ref.sha256)
            for ref in scenarios for style in config.styles for seed in seeds]
    all_jobs = [job for jobs in jobs_by_candidate.values() for job in jobs]
    results = run_jobs(all_jobs, ResultCache(cache_dir), Backend(workers=config.workers), desc="select",
                       progress=progress)
    rows = []
    for path, jobs in jobs_by_candidate.items():
        summaries = [results[job.key]["summary"] for job in jobs]
        values = np.array([completion(s) for s in summaries])
        by_scenario, rho = {}, {}
        for ref in scenarios:  # by the job's scenario: a FAMILY:random episode's summary names its own map
            mine = [k for k, job in enumerate(jobs) if job.scenario == ref.spec]
            by_scenario[ref.name] = float(np.mean(values[mine]) * 100)
            value = spearman([jobs[k].style for k in mine], [summaries[k]["aggressiveness_score"] for k in mine])
            rho[ref.name] = None if math.isnan(value) else value  # one style, or a constant score: undefined
        rows.append({"checkpoint": str(path), "step": _step_of(path), "acr_pct": float(values.mean() * 100),
                     "min_episode_pct": float(values.min() * 100), "by_scenario_pct": by_scenario,
                     "rho_by_scenario": rho,
                     "outcomes": dict(Counter(s["outcome"] for s in summaries)), "episodes": len(summaries)})
    return rows


def keeps_knob(row: dict, min_rho: float | None) -> bool:
    """Every scenario's validation ρ(style, rule aggressiveness) is at least `min_rho` (an undefined ρ fails it)."""
    if min_rho is None:
        return True
    return all(value is not None and value >= min_rho for value in row["rho_by_scenario"].values())


def pick_best(rows: list[dict], min_rho: float | None = None) -> dict:
    """Highest ACR among the candidates that keep the knob (`keeps_knob`; all of them when none does); ties by
    the worse scenario's ACR, then the later step (more training, same driving)."""
    if not rows:
        raise UserError("no candidate checkpoints to select from (train with keep_snapshots)")
    eligible = [r for r in rows if keeps_knob(r, min_rho)] or rows
    return max(eligible, key=lambda r: (round(r["acr_pct"], 6), round(min(r["by_scenario_pct"].values()), 6), r["step"]))


def select_best(ckpt_dir: Path, config: SelectionConfig, completion: Callable[[dict], float] = strict_completion,
                progress: bool = True) -> dict:
    """Score the candidates of `ckpt_dir`, copy the winner to best.pt, write selection.json; the report."""
    ckpt_dir = Path(ckpt_dir)
    candidates = candidate_checkpoints(ckpt_dir, config.latest_candidates)
    if not candidates:
        raise UserError(f"{ckpt_dir}: no snapshots/step_*.pt or last.pt to select from")
    rows = closed_loop_scores(candidates, config, ckpt_dir / "selection_cache", completion, progress)
    best = pick_best(rows, config.min_rho)
    _copy_atomic(Path(best["checkpoint"]), ckpt_dir / "best.pt")
    criterion = f"{completion.__name__} Average Completion Rate on validation seeds"
    if config.min_rho is not None:
        kept = any(keeps_knob(r, config.min_rho) for r in rows)
        criterion += (f", among the candidates with rho(style, rule aggressiveness) >= {config.min_rho} in every scenario"
                      + ("" if kept else " (none had it: among all)"))
    report = {"criterion": criterion, "min_rho": config.min_rho,
              "seeds": config.seed_list(), "styles": list(config.styles), "scenarios": list(config.scenarios),
              "best": best, "candidates": rows}
    from stage_sumo.files import write_json_atomic

    write_json_atomic(ckpt_dir / SELECTION_FILE, report)
    return report


def training_seeds(ckpt_dir: Path) -> set[int]:
    """Seeds of the episodes the run was trained and validated on, from its checkpoint's episode ids
    (`methods.training_episodes`, the one record of them), so validation never drives a training seed."""
    from stage_sumo.evaluation.methods import training_episodes

    for name in ("last.pt", "best.pt"):
        path = Path(ckpt_dir) / name
        if path.is_file():
            return {seed for _, seed in training_episodes(path)}
    return set()


def _copy_atomic(source: Path, target: Path) -> None:
    from stage_sumo.files import atomic_write

    atomic_write(target, lambda tmp: shutil.copyfile(source, tmp))
