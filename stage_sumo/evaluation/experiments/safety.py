"""(C) Safety: Average Completion Rate (strict and lenient), conflicts and throttle/brake usage, per method.

Average Completion Rate (the paper's Table I): mean ± std over episodes of the fraction of the
route driven safely, in percent. Strict (the headline): up to the first collision, off-road,
off-route, wrong-way driving or conflict (docs/safety.md); lenient: up to the first of the
failures counted before safety was measured (collision, off-road, off-route), as this
project reported it first, so the comparison with the paper stays visible. The episodes of a method: STAGE and BC+Preference at every style of the sweep;
cvae-discrete at its class styles (-1/0/1); BC and CVAE (no style input) once per seed; the
expert is the scripted `normal` preset, with the other presets reported beside it.
Throttle/brake usage (the paper's Fig. 7): the fraction of steps in each bin of the signal
-brake (when braking) / +throttle, over all of a method's episodes.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from stage_sumo.drivers.style import PRESET_AGGRESSIVENESS
from stage_sumo.evaluation.config import EvalConfig
from stage_sumo.evaluation.methods import Method
from stage_sumo.evaluation.metrics import THROTTLE_BRAKE_BINS, completion_rate, normalised

EXPERT_PRESET = "normal"
HEAVY_THROTTLE = 0.7
"""Throttle above this counts as heavy (the paper: "a higher proportion of heavy throttle")."""


def method_rows(results: list[dict], method: Method, config: EvalConfig) -> list[dict]:
    """The sweep episodes that count for a method's completion rate."""
    rows = [r for r in results if r["tag"] == "sweep" and r["method"] == method.name]
    if method.style_kind == "discrete":
        return [r for r in rows if float(r["style"]) in config.discrete_styles]
    if method.has_style:
        return [r for r in rows if float(r["style"]) in config.styles]
    return rows


def preset_rows(results: list[dict], preset: str) -> list[dict]:
    a = PRESET_AGGRESSIVENESS[preset]
    return [r for r in results if r["tag"] == "scripted" and abs(float(r["aggressiveness"]) - a) < 1e-9]


def _block(rows: list[dict]) -> dict:
    """Strict completion as `mean_pct`/`std_pct` (the headline everyone reads), lenient beside it."""
    summaries = [r["summary"] for r in rows]
    strict = completion_rate([s["route_completion"] for s in summaries])
    lenient = completion_rate([s.get("route_completion_lenient", s["route_completion"]) for s in summaries])
    outcomes = dict(sorted(Counter(s["outcome"] for s in summaries).items()))
    lenient_outcomes = dict(sorted(Counter(s.get("outcome_lenient", s["outcome"]) for s in summaries).items()))
    n = len(rows)
    return {"mean_pct": strict.mean_pct if rows else None, "std_pct": strict.std_pct if rows else None,
            "lenient_mean_pct": lenient.mean_pct if rows else None, "lenient_std_pct": lenient.std_pct if rows else None,
            "episodes": strict.episodes, "outcomes": outcomes, "outcomes_lenient": lenient_outcomes,
            "completed_pct": 100.0 * outcomes.get("completed", 0) / n if rows else None,
            "conflict_pct": 100.0 * sum(bool(s.get("conflicts")) for s in summaries) / n if rows else None,
            "wrong_way_pct": 100.0 * outcomes.get("wrong_way", 0) / n if rows else None,
            "max_decel_caused_mean": _mean([s.get("max_decel_caused") for s in summaries]),
            "min_ttc_s_median": _median([s.get("min_ttc_s") for s in summaries])}


def _mean(values) -> float | None:
    finite = [v for v in values if v is not None]
    return float(np.mean(finite)) if finite else None


def _median(values) -> float | None:
    finite = [v for v in values if v is not None]
    return float(np.median(finite)) if finite else None


def _histogram(rows: list[dict]) -> dict:
    counts = (np.sum([r["throttle_brake_counts"] for r in rows], axis=0) if rows
              else np.zeros(len(THROTTLE_BRAKE_BINS) - 1))
    fractions = normalised(counts)
    centres = (THROTTLE_BRAKE_BINS[:-1] + THROTTLE_BRAKE_BINS[1:]) / 2
    return {"bins": THROTTLE_BRAKE_BINS.tolist(), "fractions": fractions.tolist(), "steps": int(np.sum(counts)),
            "brake_fraction": float(fractions[centres < 0].sum()),
            "heavy_throttle_fraction": float(fractions[centres > HEAVY_THROTTLE].sum())}


def _entry(rows: list[dict], scenarios: list[str], by_style: bool) -> dict:
    entry = {"overall": _block(rows), "by_scenario": {s: _block([r for r in rows if r["scenario"] == s])
                                                       for s in scenarios},
             "throttle_brake": _histogram(rows)}
    if by_style:
        styles = sorted({float(r["style"]) for r in rows})
        entry["by_style"] = {f"{s:+.2f}": {"overall": _block([r for r in rows if float(r["style"]) == s]),
                                           "by_scenario": {sc: _block([r for r in rows if float(r["style"]) == s
                                                                       and r["scenario"] == sc]) for sc in scenarios},
                                           "throttle_brake": _histogram([r for r in rows if float(r["style"]) == s])}
                             for s in styles}
    return entry


def analyse(results: list[dict], methods: list[Method], config: EvalConfig, scenarios: list[str]) -> dict:
    out = {"methods": {}, "scripted": {}}
    for method in methods:
        out["methods"][method.name] = _entry(method_rows(results, method, config), scenarios, method.has_style)
    for preset in PRESET_AGGRESSIVENESS:
        out["scripted"][preset] = _entry(preset_rows(results, preset), scenarios, by_style=False)
    out["expert"] = out["scripted"][EXPERT_PRESET]
    return out
