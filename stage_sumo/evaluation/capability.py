"""The headline table: style controllability and continuity decided from measurements, and the ACR.

The paper marks ✓/✗ by design. Here each mark is a measured verdict (thresholds in
`config.CapabilityCriteria`, and restated in the report):
- controllable: in every scenario, Spearman ρ(style set, rule aggressiveness) >= min_rho, p < max_p;
- continuous: in every scenario, >= min_levels distinct increasing levels of the per-style mean
  rule score across the sweep's styles, and no decrease;
- no style input (bc, cvae, gail): ✗ for both, nothing to measure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from stage_sumo.evaluation.config import EvalConfig
from stage_sumo.evaluation.methods import LABELS, TABLE_ORDER


@dataclass(frozen=True)
class Verdict:
    """A ✓/✗ with the reason in words (shown under the table)."""

    ok: bool | None
    """None: not applicable (the expert) or not measured (method absent)."""
    reason: str


def _finite(value) -> bool:
    return value is not None and isinstance(value, (int, float)) and math.isfinite(value)


def controllability(response: dict, config: EvalConfig) -> Verdict:
    if not response.get("style_input"):
        return Verdict(False, "no style input")
    c = config.criteria
    def passes(r: dict) -> bool:
        return _finite(r["rho"]) and r["rho"] >= c.min_rho and _finite(r["p_value"]) and r["p_value"] < c.max_p

    failing = [s for s, r in response["by_scenario"].items() if not passes(r)]
    rhos = ", ".join(f"{s} {_fmt(r['rho'], '+.2f')}" for s, r in response["by_scenario"].items())
    if failing:
        return Verdict(False, f"ρ < {c.min_rho} or p ≥ {c.max_p} in {', '.join(failing)} (ρ: {rhos})")
    return Verdict(True, f"ρ ≥ {c.min_rho}, p < {c.max_p} in every scenario (ρ: {rhos})")


def continuity(response: dict, config: EvalConfig) -> Verdict:
    if not response.get("style_input"):
        return Verdict(False, "no style input")
    need = config.criteria.min_levels(len(config.styles))
    levels = ", ".join(f"{s} {r['levels']}{'' if r['monotone'] else ' (not monotone)'}"
                       for s, r in response["by_scenario"].items())
    failing = [s for s, r in response["by_scenario"].items() if r["levels"] < need or not r["monotone"]]
    if failing:
        return Verdict(False, f"fewer than {need} monotone levels of {len(config.styles)} styles in "
                              f"{', '.join(failing)} (levels: {levels})")
    return Verdict(True, f"≥ {need} monotone levels of {len(config.styles)} styles everywhere (levels: {levels})")


def _fmt(value, spec: str) -> str:
    return format(value, spec) if _finite(value) else "n/a"


def headline_rows(alignment: dict, safety: dict, config: EvalConfig) -> list[dict]:
    """One row per method of the paper's table, in its order; absent methods say so."""
    response = alignment.get("style_response", {})
    rows = []
    for name in TABLE_ORDER:
        row = {"method": name, "label": LABELS[name]}
        if name == "expert":
            overall = safety["expert"]["overall"]
            row.update(status="measured", controllability=None, continuity=None, **_completion(overall))
        elif name not in safety["methods"]:
            how = ("train it with `stage-sumo gail` into DIR/gail and pass --baselines DIR --variants ...,gail"
                   if name == "gail" else "pass --baselines DIR (see `stage-sumo eval --train-baselines`)")
            row.update(status="not evaluated", note=how)
        else:
            ctrl = controllability(response[name], config)
            cont = continuity(response[name], config)
            overall = safety["methods"][name]["overall"]
            row.update(status="measured", controllability=ctrl.ok, controllability_reason=ctrl.reason,
                       continuity=cont.ok, continuity_reason=cont.reason, **_completion(overall))
        rows.append(row)
    return rows


def _completion(overall: dict) -> dict:
    """Strict completion (the headline), lenient beside it, and the share of episodes with a conflict."""
    return {"completion_mean_pct": overall["mean_pct"], "completion_std_pct": overall["std_pct"],
            "lenient_mean_pct": overall.get("lenient_mean_pct"), "lenient_std_pct": overall.get("lenient_std_pct"),
            "conflict_pct": overall.get("conflict_pct"), "episodes": overall["episodes"]}


def targets(alignment: dict, safety: dict, config: EvalConfig) -> list[dict]:
    """The issue's targets for STAGE, each with its measured value and pass/fail."""
    out = []
    stage = safety["methods"].get("stage")
    if stage is None:
        return out
    worst = None
    for style, block in stage.get("by_style", {}).items():
        for scenario, b in block["by_scenario"].items():
            if b["mean_pct"] is not None and (worst is None or b["mean_pct"] < worst[0]):
                worst = (b["mean_pct"], scenario, style)
    out.append({"target": "Average Completion Rate (strict) ≥ 95 % at every style in every scenario",
                "measured": None if worst is None else f"lowest {worst[0]:.1f} % ({worst[1]}, style {worst[2]})",
                "passed": worst is not None and worst[0] >= 95.0})
    response = alignment["style_response"]["stage"]["by_scenario"]
    rhos = {s: r["rho"] for s, r in response.items()}
    out.append({"target": "Spearman ρ(style, rule aggressiveness) ≥ 0.9 per scenario",
                "measured": ", ".join(f"{s} {_fmt(v, '+.3f')}" for s, v in rhos.items()),
                "passed": all(_finite(v) and v >= 0.9 for v in rhos.values())})
    expert = safety["expert"]["overall"]["mean_pct"]
    mine = stage["overall"]["mean_pct"]
    gap = None if expert is None or mine is None else expert - mine
    out.append({"target": "STAGE within 5 points of the scripted expert (Average Completion Rate, strict)",
                "measured": None if gap is None else f"STAGE {mine:.1f} % vs expert {expert:.1f} % ({gap:+.1f} points)",
                "passed": gap is not None and gap <= 5.0})
    return out
