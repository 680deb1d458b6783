"""(D) Unseen maps: per network family, the same measures on the fixed map and on generated maps side by side.

A `<family>:random` scenario (results name it `<family>_random`) drives a new map per
evaluation seed (map seed = episode seed, disjoint from training by the same seed check);
when the run also holds the fixed `<family>` scenario, both columns come from the same
methods, styles and seeds. Strict and lenient ACR exactly as (C) (the mean route completion up to
the first failure, strict counting conflicts and wrong-way driving), the share of episodes completed
beside them; ρ and the continuity levels as (B)(i).
"""

from __future__ import annotations

from stage_sumo.scenarios.resolve import RANDOM

SUFFIX = f"_{RANDOM}"


def _cell(block: dict | None, response: dict | None) -> dict | None:
    if block is None:
        return None
    cell = {"strict_acr_pct": block["mean_pct"], "strict_std_pct": block["std_pct"],
            "lenient_acr_pct": block["lenient_mean_pct"], "lenient_std_pct": block["lenient_std_pct"],
            "completed_pct": block["completed_pct"], "episodes": block["episodes"], "outcomes": block["outcomes"]}
    if response is not None:
        cell.update(rho=response["rho"], p_value=response["p_value"], levels=response["levels"],
                    monotone=response["monotone"])
    return cell


def analyse(alignment: dict, safety: dict, scenarios: list[str]) -> dict:
    """{family: {"fixed": name or None, "unseen": name, "methods": {method: {"fixed": cell, "unseen": cell}}}}."""
    out = {}
    for unseen in (s for s in scenarios if s.endswith(SUFFIX)):
        family = unseen[: -len(SUFFIX)]
        fixed = family if family in scenarios else None
        methods = {}
        for name, entry in list(safety["methods"].items()) + [("expert", safety["expert"])]:
            response = alignment["style_response"].get(name, {})
            by_scenario = response.get("by_scenario", {}) if response.get("style_input") else {}
            methods[name] = {side: _cell(entry["by_scenario"].get(sc), by_scenario.get(sc)) if sc else None
                             for side, sc in (("fixed", fixed), ("unseen", unseen))}
        out[family] = {"fixed": fixed, "unseen": unseen, "methods": methods}
    return out
