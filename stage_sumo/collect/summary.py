"""The table `stage-sumo collect` prints: per (scenario, driver), rates and means of the manifest's episode metrics.

The per-episode numbers are `stage_sumo.episode_metrics`' (the manifest's `metrics`); this module only
aggregates and formats them.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

SUMMARY_COLUMNS = ("scenario", "driver", "episodes", "completed", "collision", "conflict", "mean speed",
                   "mean throttle", "median gap", "overtakes / lane chg")


def summary_rows(entries: list[dict]) -> list[dict]:
    """One row per (scenario, driver) over manifest entries: rates, means and medians of episode metrics."""
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for e in entries:
        groups[(e["scenario"], e["driver"])].append(e)
    rows = []
    for (scenario, driver), items in sorted(groups.items()):
        m = [e.get("metrics") or {} for e in items]

        def values(key):
            return [x[key] for x in m if x.get(key) is not None]

        n = len(items)
        gaps = values("median_gap_m")
        rows.append({
            "scenario": scenario, "driver": driver, "episodes": n,
            "completion_rate": sum(e["outcome"] == "completed" for e in items) / n,
            "collision_rate": sum(e["outcome"] == "collision" for e in items) / n,
            # Episodes with at least one conflict, ended by it or (record-only) not.
            "conflict_rate": sum(e["outcome"] == "conflict" or bool((e.get("metrics") or {}).get("conflicts"))
                                 for e in items) / n,
            "mean_speed_mps": float(np.mean(values("mean_speed_mps"))) if values("mean_speed_mps") else math.nan,
            "mean_throttle": float(np.mean(values("mean_throttle"))) if values("mean_throttle") else math.nan,
            "median_gap_m": float(np.median(gaps)) if gaps else math.nan,
            "overtakes": float(np.mean(values("overtakes"))) if values("overtakes") else 0.0,
            "lane_changes": float(np.mean(values("lane_changes"))) if values("lane_changes") else 0.0,
        })
    return rows


def format_summary(rows: list[dict]) -> str:
    """A plain-text table (rates in %, speeds in m/s, gaps in m; overtakes and lane changes per episode).

    `conflict`: share of episodes with at least one conflict (docs/safety.md), whether it ended them or not.
    """
    lines = []
    cells = [list(SUMMARY_COLUMNS)]
    for r in rows:
        cells.append([r["scenario"], r["driver"], str(r["episodes"]), f"{100 * r['completion_rate']:.0f}%",
                      f"{100 * r['collision_rate']:.0f}%", f"{100 * r['conflict_rate']:.0f}%",
                      _num(r["mean_speed_mps"], "{:.2f} m/s"),
                      _num(r["mean_throttle"], "{:.3f}"), _num(r["median_gap_m"], "{:.1f} m"),
                      f"{r['overtakes']:.2f} / {r['lane_changes']:.2f}"])
    widths = [max(len(row[i]) for row in cells) for i in range(len(SUMMARY_COLUMNS))]
    for k, row in enumerate(cells):
        lines.append("  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths))))
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _num(v: float, fmt: str) -> str:
    return "-" if v is None or not math.isfinite(v) else fmt.format(v)
