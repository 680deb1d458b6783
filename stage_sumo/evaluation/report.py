"""The Markdown report: the headline table in the paper's layout, then each experiment's numbers.

It only formats what `results.json` holds (the same dictionary), so the report and the JSON
never disagree.
"""

from __future__ import annotations

import math

from stage_sumo.evaluation.config import EvalConfig
from stage_sumo.evaluation.methods import LABELS

MARK = {True: "✔", False: "✘", None: "-"}


def _num(value, spec: str = ".2f", missing: str = "n/a") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return missing
    return format(value, spec)


def _acr(block: dict, lenient: bool = False) -> str:
    mean, std = ("lenient_mean_pct", "lenient_std_pct") if lenient else ("mean_pct", "std_pct")
    if block is None or block.get(mean) is None:
        return "n/a"
    return f"{block[mean]:.1f} (±{block[std]:.1f})"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines + [""]


def _headline(results: dict) -> list[str]:
    rows = []
    for row in results["table"]:
        if row["status"] == "not evaluated":
            rows.append([row["label"], "not evaluated", "not evaluated", row["note"], "", ""])
        else:
            block = {"mean_pct": row["completion_mean_pct"], "std_pct": row["completion_std_pct"],
                     "lenient_mean_pct": row.get("lenient_mean_pct"), "lenient_std_pct": row.get("lenient_std_pct")}
            label = f"**{row['label']}**" if row["method"] == "stage" else row["label"]
            rows.append([label, MARK[row["controllability"]], MARK[row["continuity"]],
                         f"{_acr(block)}, n = {row['episodes']}", _acr(block, lenient=True),
                         _num(row.get("conflict_pct"), ".0f")])
    lines = _table(["Method", "Style Controllability", "Style Continuity", "Average Completion Rate / % (strict)",
                    "ACR / % (lenient)", "episodes with a conflict / %"], rows)
    return lines + ["Strict: the route driven up to the first collision, off-road, off-route, wrong-way driving or "
                    "conflict (another car forced to brake harder than 6 m/s², or TTC < 1 s; docs/safety.md). "
                    "Lenient: up to the first collision, off-road or off-route only, as measured before.", ""]


def _decisions(results: dict, config: EvalConfig) -> list[str]:
    c = config.criteria
    lines = [
        "How the marks are decided (measured, not by design; thresholds in `CapabilityCriteria`):",
        f"- **Controllability ✔** when, in every scenario, Spearman ρ between the style set and the rule "
        f"aggressiveness score of the resulting episode (over styles × seeds) is ≥ {c.min_rho} with p < {c.max_p}.",
        f"- **Continuity ✔** when, in every scenario, the per-style mean rule score has ≥ "
        f"{c.min_levels(len(config.styles))} distinct increasing levels over the {len(config.styles)} styles and never "
        f"decreases (a step counts when the same-seed mean difference exceeds max({c.level_floor}, "
        f"{c.level_se_multiple} × its standard error)).",
        "- Methods without a style input (BC, GAIL, CVAE) get ✘ for both; the paper marks CVAE and GAIL as "
        "continuous because their latent is continuous, but a user cannot set it, so here it does not count.",
        "- GAIL is trained online by `stage-sumo gail` (PPO in SUMO against a discriminator on the same "
        "demonstrations); its budget is in its checkpoint's summary. The expert is the scripted `normal` driver.",
        "",
    ]
    for row in results["table"]:
        if row["status"] == "measured" and row["method"] != "expert":
            lines.append(f"- {row['label']}: controllability: {row['controllability_reason']}; "
                         f"continuity: {row['continuity_reason']}.")
    return lines + [""]


def _setup(results: dict, config: EvalConfig) -> list[str]:
    run = results["run"]
    seeds = results["seeds"]
    lines = [f"Command: `{run['command']}`", "",
             f"- scenarios: {', '.join(results['scenarios'])}; seeds {seeds[0]}–{seeds[-1]} ({len(seeds)} per "
             f"scenario, never used in training: checked against each checkpoint's episode list)",
             f"- styles: {', '.join(f'{s:+.1f}' for s in config.styles)}; policy output executed as "
             f"`{config.execute}`{' inside the shield (drivers/shield.py)' if config.shield else ''}; "
             f"episode cap: {config.max_steps or 'the scenario time limit'}",
             f"- episodes driven: {run['episodes']} ({run['episodes_cached']} reused from an interrupted run), "
             f"wall time {run['wall_s'] / 60:.1f} min with {config.workers} worker(s)", ""]
    rows = [[LABELS.get(m["name"], m["name"]), m["name"], f"`{m['checkpoint']}`", m["sha256"][:12], m["style_kind"]]
            for m in results["methods"]]
    return lines + _table(["Method", "variant", "checkpoint (relative to this report)", "sha256", "style input"], rows)


def _targets(results: dict) -> list[str]:
    if not results["targets"]:
        return ["(no STAGE checkpoint evaluated)", ""]
    rows = [[t["target"], t["measured"] or "n/a", "pass" if t["passed"] else "**miss**"] for t in results["targets"]]
    return _table(["Target (issue 7)", "Measured", ""], rows)


def _behaviour(results: dict) -> list[str]:
    lines = ["![style behaviour](style_behaviour.png)", "",
             "STAGE from the same start state (the first evaluation seed) at each style; one row per scenario.", ""]
    for scenario, cells in results["behaviour"].items():
        rows = [[style, c["outcome"], _num(100 * c["route_completion"], ".0f"), _num(c["mean_speed_mps"]),
                 _num(c["aggressiveness_score"]), c["lane_changes"], _num(c["min_gap_m"], ".1f"), c["steps"]]
                for style, c in cells.items()]
        lines += [f"**{scenario}**", ""]
        lines += _table(["style", "outcome", "route %", "mean speed m/s", "rule score", "lane changes",
                         "min gap m", "steps"], rows)
    return lines


def _alignment(results: dict) -> list[str]:
    a = results["alignment"]
    lines = ["### (i) Style → rule aggressiveness", "", "![style response](style_response.png)", ""]
    rows = []
    for name, entry in a["style_response"].items():
        if not entry.get("style_input"):
            rows.append([LABELS.get(name, name), "all", "no style input", "", "", ""])
            continue
        for scenario, r in entry["by_scenario"].items():
            means = ", ".join(f"{s}: {_num(v)}" for s, v in r["mean_score_by_style"].items())
            rows.append([LABELS.get(name, name), scenario, _num(r["rho"], "+.3f"), _num(r["p_value"], ".1e"),
                         f"{r['levels']}{'' if r['monotone'] else ' (not monotone)'}", means])
    lines += _table(["Method", "scenario", "Spearman ρ", "p", "levels", "mean rule score by style"], rows)

    imitation = a["imitation"]
    lines += ["### (ii) Imitation of a recorded style sequence", "",
              "A held-out `mixed` scripted episode is encoded with STAGE's style encoder (the benchmark); STAGE "
              "and CVAE+Discrete Style are driven from the same seed with that sequence as their style "
              "(clipped to [−1, 1]); each generated episode is re-encoded with the method's own encoder "
              "(CVAE+Discrete: classes −1/0/+1) and compared with the benchmark (Spearman over common steps). "
              "Jitter: mean |Δ style| per second.", ""]
    if imitation["episodes"]:
        lines += ["![imitation](imitation.png)", ""]
        rows = []
        for name, s in imitation["summary"].items():
            per = ", ".join(f"{sc}: {_num(b['mean'], '.2f')}" for sc, b in s["by_scenario"].items())
            undefined = f" (+{s['rho']['undefined']} constant: ρ undefined)" if s["rho"]["undefined"] else ""
            completion = s["route_completion"]["mean"]
            rows.append([LABELS.get(name, name), f"{_num(s['rho']['mean'], '.3f')} ± {_num(s['rho']['std'], '.3f')}",
                         f"{s['rho']['n']}{undefined}", per, _num(s["jitter_per_s"]["mean"], ".3f"),
                         _num(None if completion is None else 100 * completion, ".0f")])
        bench = imitation["benchmark_route_completion"]["mean"]
        rows.append(["benchmark (scripted, STAGE-encoded)", "", "", "",
                     _num(imitation["benchmark_jitter_per_s"]["mean"], ".3f"),
                     _num(None if bench is None else 100 * bench, ".0f")])
        lines += _table(["Method", "Spearman ρ (mean ± std)", "episodes", "by scenario", "jitter /s",
                         "replay route %"], rows)
        lines += ["ρ is computed over the steps both episodes have; a replay that fails early is compared on "
                  "its first part only (see its route %).", ""]
    else:
        lines += ["(not run: needs a STAGE checkpoint and --imitation-episodes ≥ 1)", ""]

    lines += ["### (iii) Scripted aggressiveness → encoded style", ""]
    if a["scripted_encoding"]:
        lines += ["![scripted encoding](scripted_encoding.png)", ""]
        rows = []
        for name, e in a["scripted_encoding"].items():
            per = ", ".join(f"{sc}: {_num(b['rho'], '+.2f')}" for sc, b in e["by_scenario"].items())
            levels = ", ".join(f"{lvl}: {_num(b['mean'], '+.2f')}"
                               for lvl, b in e["pooled"]["mean_encoded_by_aggressiveness"].items())
            rows.append([f"{LABELS.get(name, name)} encoder", _num(e["pooled"]["rho"], "+.3f"), e["pooled"]["n"], per,
                         levels])
        lines += _table(["Encoder", "pooled ρ", "episodes", "ρ by scenario", "mean encoded style by aggressiveness"],
                        rows)
    return lines


def _safety(results: dict, config: EvalConfig) -> list[str]:
    s = results["safety"]
    scenarios = results["scenarios"]
    lines = ["![completion](completion.png)", "", "**Average Completion Rate (%) by scenario, strict | lenient**", ""]
    rows = []
    for name, entry in list(s["methods"].items()) + [("expert", s["expert"])]:
        o = entry["overall"]
        rows.append([LABELS.get(name, name), f"{_acr(o)} \\| {_acr(o, lenient=True)}"]
                    + [f"{_acr(entry['by_scenario'][sc])} \\| {_acr(entry['by_scenario'][sc], lenient=True)}"
                       for sc in scenarios]
                    + [_num(o["completed_pct"], ".0f"), _num(o.get("conflict_pct"), ".0f"),
                       ", ".join(f"{k} {v}" for k, v in o["outcomes"].items())])
    lines += _table(["Method", "all"] + scenarios + ["completed %", "conflict %", "first failure"], rows)
    for name, entry in s["methods"].items():
        if "by_style" not in entry:
            continue
        lines += [f"**{LABELS.get(name, name)} by style**", ""]
        rows = [[style, _acr(b["overall"])] + [_acr(b["by_scenario"][sc]) for sc in scenarios]
                + [_num(100 * b["throttle_brake"]["brake_fraction"], ".0f"),
                   _num(100 * b["throttle_brake"]["heavy_throttle_fraction"], ".0f")]
                for style, b in entry["by_style"].items()]
        lines += _table(["style", "all"] + scenarios + ["brake % of steps", "heavy throttle %"], rows)
    lines += ["**Scripted presets** (strict \\| lenient; conflict %: episodes with a conflict)", ""]
    rows = [[preset, f"{_acr(e['overall'])} \\| {_acr(e['overall'], lenient=True)}"]
            + [f"{_acr(e['by_scenario'][sc])} \\| {_acr(e['by_scenario'][sc], lenient=True)}" for sc in scenarios]
            + [_num(e["overall"].get("conflict_pct"), ".0f")]
            for preset, e in s["scripted"].items()]
    lines += _table(["preset", "all"] + scenarios + ["conflict %"], rows)
    lines += ["![throttle and brake](throttle_brake.png)", "",
              "Throttle/brake usage: fraction of steps per bin of −brake (braking) / +throttle over all of a "
              "method's episodes (as the paper's Fig. 7).", ""]
    return lines


def _maps(results: dict) -> list[str]:
    lines = ["Per network family: the fixed map beside generated maps never seen in training (a new map per "
             "evaluation seed, `--scenario FAMILY:random`). Strict and lenient ACR as in (C); completed: episodes "
             "completed (%); ρ: Spearman ρ(style, rule aggressiveness); levels: monotone style levels.", ""]
    for family, block in results["maps"].items():
        rows = []
        for name, cells in block["methods"].items():
            row = [LABELS.get(name, name)]
            for side in ("fixed", "unseen"):
                c = cells[side]
                if c is None:
                    row += ["-"] * 5
                    continue
                levels = "-" if c.get("levels") is None else f"{c['levels']}{'' if c['monotone'] else ' (not monotone)'}"
                row += [_acr({"mean_pct": c["strict_acr_pct"], "std_pct": c["strict_std_pct"]}),
                        _acr({"mean_pct": c["lenient_acr_pct"], "std_pct": c["lenient_std_pct"]}),
                        _num(c["completed_pct"], ".0f"), _num(c.get("rho"), "+.3f", "-"), levels]
            rows.append(row)
        fixed = block["fixed"] or "(not in this run)"
        lines += [f"**{family}**: fixed `{fixed}` | unseen `{block['unseen']}`", ""]
        lines += _table(["Method", "fixed strict ACR", "fixed lenient ACR", "fixed completed %", "fixed ρ",
                         "fixed levels", "unseen strict ACR", "unseen lenient ACR", "unseen completed %", "unseen ρ",
                         "unseen levels"], rows)
    return lines


def render(results: dict, config: EvalConfig) -> str:
    lines = ["# STAGE on SUMO: evaluation report", ""]
    lines += ["## Comparison (the paper's Table I, measured here)", ""]
    lines += _headline(results) + _decisions(results, config)
    lines += ["## Targets", ""] + _targets(results)
    lines += ["## Setup", ""] + _setup(results, config)
    lines += ["## (A) Style behaviour", ""] + _behaviour(results)
    lines += ["## (B) Style alignment", ""] + _alignment(results)
    lines += ["## (C) Safety", ""] + _safety(results, config)
    if results.get("maps"):
        lines += ["## (D) Unseen maps", ""] + _maps(results)
    lines += ["Raw per-episode summaries: `episodes.jsonl`; every number above: `results.json`.", ""]
    return "\n".join(lines)
