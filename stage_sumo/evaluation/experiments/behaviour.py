"""(A) Style behaviour: STAGE from the same start state (the first evaluation seed) at every style.

The paper's Fig. 4 shows, per scenario, the planned 1 s trajectory at increasing style values.
Here each cell is one closed-loop episode: its driven path, the plans kept every
`plan_every_steps` steps, the traffic at those instants, and its speed profile.
"""

from __future__ import annotations

from stage_sumo.evaluation.config import EvalConfig

CELL_FIELDS = ("outcome", "route_completion", "mean_speed_mps", "mean_throttle", "brake_fraction", "lane_changes",
               "aggressiveness_score", "min_gap_m", "steps")


def figure_runs(results: list[dict], config: EvalConfig) -> dict[str, dict[float, dict]]:
    """{scenario: {style: result with path}} of STAGE's first-seed sweep episodes."""
    cells: dict[str, dict[float, dict]] = {}
    for r in results:
        if r["tag"] == "sweep" and r["method"] == "stage" and r["seed"] == config.first_seed and "path" in r:
            cells.setdefault(r["scenario"], {})[float(r["style"])] = r
    return {s: dict(sorted(c.items())) for s, c in cells.items()}


def analyse(results: list[dict], config: EvalConfig) -> dict:
    """Per scenario and style: what the figure's episode did (outcome, progress, speed, rule score)."""
    return {scenario: {f"{style:+.2f}": {k: r["summary"].get(k) for k in CELL_FIELDS} for style, r in cells.items()}
            for scenario, cells in figure_runs(results, config).items()}
