"""One evaluation end to end: check inputs, drive every episode (resumably), analyse, write the report.

Nothing half-written is ever left as if complete: the report is assembled in a staging
directory beside REPORT_DIR (`.<name>.partial/`, which also caches finished episodes so an
interrupted run resumes) and only renamed to REPORT_DIR when every file is written.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
from pathlib import Path

from stage_sumo import __version__
from stage_sumo.errors import UserError
from stage_sumo.evaluation import capability, plots, report
from stage_sumo.evaluation.config import EvalConfig
from stage_sumo.evaluation.experiments import alignment, behaviour, maps, plan, safety
from stage_sumo.evaluation.methods import Method, check_unseen, portable_checkpoint_path
from stage_sumo.evaluation.runner import ResultCache, run_jobs

RESULTS_FORMAT = "stage-sumo-eval"
RESULTS_FORMAT_VERSION = 1
REPORT_FILES = ("report.md", "results.json", "episodes.jsonl", "style_behaviour.png", "style_response.png",
                "imitation.png", "scripted_encoding.png", "throttle_brake.png", "completion.png")


@dataclasses.dataclass(frozen=True)
class ScenarioRef:
    """A scenario as jobs name it (a `ScenarioSource.spec`), as results name it (its label), and a digest.

    The digest (parameters + network sources, or family file + generator version) is part of every
    episode's cache key: an edited scenario.yaml must not let an interrupted run resume with episodes
    of the old scenario.
    """

    spec: str
    name: str
    sha256: str = ""


def resolve_scenarios(arg: str) -> list[ScenarioRef]:
    """`--scenario` (see `stage_sumo.scenarios.resolve`), each item checked now (a one-line error if unknown)."""
    from stage_sumo.scenarios import resolve_scenarios as resolve

    return [ScenarioRef(s.spec, s.label, s.digest()) for s in resolve(arg)]


def prepare_output(out: Path, overwrite: bool, fresh: bool) -> Path:
    """Check REPORT_DIR can be (re)written; return the staging directory (created, writable)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out '{out}' is a file; give a directory for the report")
    if out.is_dir() and any(out.iterdir()):
        if not _is_report(out):
            # --overwrite replaces the whole directory: never do that to something that is not ours.
            raise UserError(f"--out '{out}' is a non-empty directory that is not a stage-sumo eval report; "
                            "give a new or empty directory")
        if not overwrite:
            raise UserError(f"--out '{out}' already holds a report; pass --overwrite to replace it")
    staging = out.parent / f".{out.name}.partial"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if fresh and staging.exists():
            shutil.rmtree(staging)
        staging.mkdir(exist_ok=True)
        probe = staging / ".write-test"
        probe.write_text("ok")
        probe.unlink()
        if out.is_dir() and not os.access(out, os.W_OK):
            raise PermissionError(f"'{out}' is not writable")
    except OSError as err:
        raise UserError(f"cannot write the report to '{out}': {err.strerror or err}") from None
    return staging


def _is_report(directory: Path) -> bool:
    """A directory this command wrote: its results.json has our format, and nothing else is in it."""
    try:
        payload = json.loads((directory / "results.json").read_text())
    except (OSError, json.JSONDecodeError):
        return False
    extra = [p.name for p in directory.iterdir() if p.name not in REPORT_FILES]
    return isinstance(payload, dict) and payload.get("format") == RESULTS_FORMAT and not extra


def finish_output(staging: Path, out: Path) -> None:
    """Swap the finished report into place (a rename), then drop the staging cache."""
    built = staging / "report"
    if out.exists():
        trash = staging / "previous"
        os.replace(out, trash)
    os.replace(built, out)
    shutil.rmtree(staging, ignore_errors=True)


def clean(value):
    """JSON-safe: NaN/inf -> None, tuples -> lists, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    return value


def evaluate(config: EvalConfig, methods: list[Method], scenarios: list[ScenarioRef], out: Path, *,
             overwrite: bool = False, fresh: bool = False, progress: bool = True, command: str = "") -> Path:
    started = time.perf_counter()
    out = Path(out)
    staging = prepare_output(out, overwrite, fresh)
    names = [s.name for s in scenarios]
    specs = [s.spec for s in scenarios]
    digests = {s.spec: s.sha256 for s in scenarios}
    check_unseen(methods, names, sorted(set(config.seed_list) | set(config.imitation_seeds)))
    cache = ResultCache(staging / "episodes")

    round_one = (plan.sweep_jobs(config, methods, specs) + plan.scripted_jobs(config, methods, specs)
                 + plan.imitation_source_jobs(config, methods, specs))
    round_one = [dataclasses.replace(j, scenario_sha256=digests[j.scenario]) for j in round_one]
    keys = {j.key for j in round_one}
    cached = sum(cache.path(k).is_file() for k in keys)
    if progress:
        print(f"stage-sumo eval: {len(keys)} episodes in round one ({cached} cached), {config.backend.describe()}",
              flush=True)
    results = run_jobs(round_one, cache, config.backend, "episodes", progress,
                       torch_threads=config.torch_threads)
    sources = [j for j in round_one if j.tag == "imitation-source"]
    replays = plan.imitation_replay_jobs(config, methods, sources, results)
    replay_keys = {j.key for j in replays}
    cached += sum(cache.path(k).is_file() for k in replay_keys)
    if replays:
        results.update(run_jobs(replays, cache, config.backend, "imitation replays", progress,
                                torch_threads=config.torch_threads))

    # A fixed order (not the order workers finished in): sums, and so every number, match a serial run.
    rows = sorted(results.values(), key=_row_order)
    analysed = {
        "behaviour": behaviour.analyse(rows, config),
        "alignment": {"style_response": alignment.style_response(rows, methods, config, names),
                      "imitation": alignment.imitation(rows),
                      "scripted_encoding": alignment.scripted_encoding(rows, methods, names)},
        "safety": safety.analyse(rows, methods, config, names),
    }
    analysed["maps"] = maps.analyse(analysed["alignment"], analysed["safety"], names)
    analysed = clean(analysed)
    payload = {
        "format": RESULTS_FORMAT, "format_version": RESULTS_FORMAT_VERSION,
        "project_version": __version__,
        "run": {"command": command, "episodes": len(results), "episodes_cached": cached,
                "wall_s": round(time.perf_counter() - started, 1), "workers": config.workers},
        "config": clean(dataclasses.asdict(config)),
        "methods": [{**{k: v for k, v in dataclasses.asdict(m).items() if k != "observation_shapes"},
                     "checkpoint": portable_checkpoint_path(m.checkpoint, out)} for m in methods],
        "scenarios": names, "seeds": config.seed_list,
        "table": clean(capability.headline_rows(analysed["alignment"], analysed["safety"], config)),
        "targets": clean(capability.targets(analysed["alignment"], analysed["safety"], config)),
        **analysed,
    }

    built = staging / "report"
    if built.exists():
        shutil.rmtree(built)
    built.mkdir()
    write_figures(built, rows, payload, config, scenarios)
    with open(built / "episodes.jsonl", "w") as handle:
        for r in rows:
            handle.write(json.dumps(clean(r), allow_nan=False) + "\n")
    payload["run"]["wall_s"] = round(time.perf_counter() - started, 1)
    (built / "results.json").write_text(json.dumps(payload, indent=1, allow_nan=False) + "\n")
    (built / "report.md").write_text(report.render(payload, config))  # last: a report.md means complete
    finish_output(staging, out)
    return out


def _row_order(r: dict) -> tuple:
    def number(v):
        return -2.0 if v is None else float(v)
    return (r["tag"], r["method"], r["scenario"], r["seed"], number(r.get("style")), number(r.get("aggressiveness")),
            r["key"])


def write_figures(directory: Path, rows: list[dict], payload: dict, config: EvalConfig,
                  scenarios: list[ScenarioRef]) -> None:
    from stage_sumo.scenarios import resolve_scenario
    from stage_sumo.sim.netbuild import build_network
    from stage_sumo.sim.roadmap import RoadMap
    from stage_sumo.sim.world import WorldConfig

    names = [s.name for s in scenarios]
    roadmaps = {}
    for ref in scenarios:
        scenario = resolve_scenario(ref.spec).scenario(config.first_seed)  # the figure's episodes use first_seed
        roadmaps[ref.name] = RoadMap(build_network(scenario), scenario)
    runs = behaviour.figure_runs(rows, config)
    by_key = {r["key"]: r for r in rows}
    step_length_s = WorldConfig().step_length_s  # the worlds the evaluation's jobs drive in
    plots.behaviour_grid(directory / "style_behaviour.png", runs, roadmaps, step_length_s)
    plots.style_response(directory / "style_response.png", payload["alignment"]["style_response"], names)
    plots.imitation(directory / "imitation.png", by_key, payload["alignment"]["imitation"], step_length_s)
    plots.scripted_encoding(directory / "scripted_encoding.png", payload["alignment"]["scripted_encoding"], names)
    histograms = {name: e["throttle_brake"] for name, e in payload["safety"]["methods"].items()}
    histograms["expert"] = payload["safety"]["expert"]["throttle_brake"]
    plots.throttle_brake(directory / "throttle_brake.png", histograms)
    plots.completion(directory / "completion.png", payload["safety"], names)
