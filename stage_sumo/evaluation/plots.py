"""The report's figures (PNG), drawn with matplotlib's object API (no pyplot, no display needed).

Each function takes the analysed results and writes one file; none of them computes a number
that the report states (those come from the experiments), they only draw them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from stage_sumo.evaluation.methods import LABELS
from stage_sumo.sim.geometry import box_corners

DPI = 110
METHOD_COLOURS = {"stage": "tab:blue", "bc-pref": "tab:green", "cvae-discrete": "tab:orange", "bc": "tab:gray",
                  "gail": "tab:red", "cvae": "tab:purple", "expert": "black"}


def panel_label(index: int) -> str:
    """Panel letters a, b, ..., z, aa, ab, ...: a 20-scenario sweep has 60 panels, more than the alphabet."""
    label = ""
    index += 1
    while index:
        index, rest = divmod(index - 1, 26)
        label = chr(97 + rest) + label
    return label


def _style_colour(style: float):
    from matplotlib import colormaps

    # plasma without its pale yellow end: every style stays visible on white.
    return colormaps["plasma"](0.85 * (style + 1.0) / 2.0)


def _road_image(roadmap, bounds) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """The drivable area and lane markings inside `bounds` (x0, x1, y0, y1), as the raster the BEV is cut from.

    Returns an RGB uint8 image and its extent for `imshow`. Only the raster's pixels inside the bounds
    (plus one) are coloured: the whole map's raster is several times larger than a cell, and drawing
    all of it at full size for every cell was most of the report's figure time.
    """
    from stage_sumo.sim.roadmap import DRIVABLE_BIT, MARKING_BIT

    r = roadmap.raster
    h, w = r.layers.shape
    col0 = min(max(int(math.floor((bounds[0] - r.x0) / r.resolution)) - 1, 0), w - 1)
    col1 = min(max(int(math.ceil((bounds[1] - r.x0) / r.resolution)) + 1, col0 + 1), w)
    row0 = min(max(int(math.floor((r.y1 - bounds[3]) / r.resolution)) - 1, 0), h - 1)
    row1 = min(max(int(math.ceil((r.y1 - bounds[2]) / r.resolution)) + 1, row0 + 1), h)
    layers = r.layers[row0:row1, col0:col1]
    image = np.full(layers.shape + (3,), 237, dtype=np.uint8)  # 0.93 grey: off the road
    image[(layers & DRIVABLE_BIT) > 0] = 158  # 0.62 grey: drivable
    image[(layers & MARKING_BIT) > 0] = 255
    extent = (r.x0 + col0 * r.resolution, r.x0 + col1 * r.resolution,
              r.y1 - row1 * r.resolution, r.y1 - row0 * r.resolution)
    return image, extent


def _road(ax, image: np.ndarray, extent, bounds) -> None:
    """Draw `_road_image`'s output in a map cell limited to `bounds`."""
    ax.imshow(image, extent=extent, origin="upper", interpolation="nearest", zorder=0)
    ax.set_xlim(bounds[0], bounds[1])
    ax.set_ylim(bounds[2], bounds[3])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _boxes(ax, rows, colour, z) -> None:
    for x, y, heading, length, width in rows:
        corners = box_corners(x, y, heading, length, width)[0]
        ax.add_patch(Polygon(corners, closed=True, facecolor=colour, edgecolor="black", linewidth=0.5, zorder=z))


def _row_bounds(cells: dict, margin_m: float = 12.0) -> tuple[float, float, float, float]:
    xs = np.concatenate([[v for v in c["path"]["x"] if v is not None] for c in cells.values()])
    ys = np.concatenate([[v for v in c["path"]["y"] if v is not None] for c in cells.values()])
    x0, x1, y0, y1 = xs.min() - margin_m, xs.max() + margin_m, ys.min() - margin_m, ys.max() + margin_m
    # Square-ish cells: pad the shorter side.
    span = max(x1 - x0, y1 - y0)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return cx - span / 2, cx + span / 2, cy - span / 2, cy + span / 2


def behaviour_grid(path: Path, figure_runs: dict[str, dict[float, dict]], roadmaps: dict, step_length_s: float) -> None:
    """(A) scenarios x styles: road, driven path, planned 1 s trajectories, traffic at one instant; speeds."""
    scenarios = list(figure_runs)
    styles = sorted({s for cells in figure_runs.values() for s in cells})
    ncols = len(styles) + 1
    fig = Figure(figsize=(2.7 * ncols, 2.8 * max(1, len(scenarios))), dpi=DPI)
    for i, scenario in enumerate(scenarios):
        cells = figure_runs[scenario]
        bounds = _row_bounds(cells)
        road, extent = _road_image(roadmaps[scenario], bounds)  # one per row: its cells share the bounds
        # One instant for the whole row (the same time after the same start): how far each style got.
        shortest = min(len(c["path"]["x"]) for c in cells.values())
        for j, style in enumerate(styles):
            ax = fig.add_subplot(len(scenarios), ncols, i * ncols + j + 1)
            cell = cells.get(style)
            if cell is None:
                ax.set_axis_off()
                continue
            _road(ax, road, extent, bounds)
            snaps = cell.get("snapshots") or []
            key = min(snaps, key=lambda s: abs(s["step"] - shortest // 2)) if snaps else None
            if key is not None:
                _boxes(ax, key["traffic"], "tab:blue", 3)
            ax.plot(cell["path"]["x"], cell["path"]["y"], color="gold", linewidth=1.4, zorder=2)
            for plan in cell.get("plans") or []:
                ax.plot(plan["x"], plan["y"], color="red", linestyle=":", linewidth=1.6, zorder=4)
            if key is not None:
                _boxes(ax, [key["ego"]], "gold", 5)
            s = cell["summary"]
            ax.set_title(f"({panel_label(i * len(styles) + j)}) s = {style:+.1f}\n{s['outcome']}, "
                         f"{100 * s['route_completion']:.0f} % of route", fontsize=8)
            if j == 0:
                ax.set_ylabel(scenario, fontsize=9)
        ax = fig.add_subplot(len(scenarios), ncols, i * ncols + ncols)
        for style, cell in cells.items():
            speed = np.asarray([v if v is not None else np.nan for v in cell["path"]["speed"]])
            ax.plot(np.arange(1, len(speed) + 1) * step_length_s, speed, color=_style_colour(style),
                    label=f"{style:+.1f}", linewidth=1.2)
        ax.set_xlabel("t (s)", fontsize=8)
        ax.set_ylabel("speed (m/s)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_title(f"{scenario}: speed", fontsize=8)
        ax.legend(fontsize=6, title="style", title_fontsize=6)
    fig.suptitle("STAGE from the same start state at increasing style (red dotted: planned 1 s trajectory every "
                 "2 s; yellow: ego path and ego; blue: traffic at one common instant)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)


def style_response(path: Path, response: dict, scenarios: list[str]) -> None:
    """(B-i) mean rule aggressiveness score (± std over seeds) against the style, per scenario."""
    fig = Figure(figsize=(4.0 * len(scenarios), 3.3), dpi=DPI)
    for k, scenario in enumerate(scenarios):
        ax = fig.add_subplot(1, len(scenarios), k + 1)
        for name, entry in response.items():
            if not entry.get("style_input") or scenario not in entry["by_scenario"]:
                continue
            r = entry["by_scenario"][scenario]
            styles = [float(s) for s in r["mean_score_by_style"]]
            means = [np.nan if v is None else v for v in r["mean_score_by_style"].values()]
            stds = [np.nan if v is None else v for v in r["std_score_by_style"].values()]
            rho = r["rho"]
            ax.errorbar(styles, means, yerr=stds, marker="o", capsize=3, color=METHOD_COLOURS.get(name),
                        label=f"{LABELS.get(name, name)} (ρ {rho:+.2f})" if rho is not None and math.isfinite(rho)
                        else f"{LABELS.get(name, name)} (ρ n/a)")
        ax.set_title(scenario, fontsize=9)
        ax.set_xlabel("style value")
        ax.set_ylabel("rule aggressiveness score")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def imitation(path: Path, results_by_key: dict[str, dict], imitation_result: dict, step_length_s: float) -> None:
    """(B-ii) the benchmark style sequence and the two imitations, one source episode per scenario."""
    firsts = {}
    for entry in imitation_result["episodes"]:
        firsts.setdefault(entry["scenario"], entry)
    fig = Figure(figsize=(5.0 * max(1, len(firsts)), 3.3), dpi=DPI)
    for k, (scenario, entry) in enumerate(firsts.items()):
        ax = fig.add_subplot(1, max(1, len(firsts)), k + 1)
        bench = np.asarray(results_by_key[entry["source_key"]]["encoded"]["stage"])
        t = np.arange(len(bench)) * step_length_s
        a = entry["aggressiveness"]
        ax.plot(t, bench, "--", color="tab:green", label=f"scripted driver (aggressiveness {a:.2f}), STAGE-encoded")
        styles = {"stage": ("-", "tab:blue"), "cvae-discrete": ("--", "tab:orange")}
        for name, m in sorted(entry["methods"].items(), key=lambda item: item[0] != "stage"):
            seq = np.asarray(results_by_key[m["replay_key"]]["encoded"][name])
            line, colour = styles.get(name, ("-", None))
            rho = m["rho"]
            label = f"{LABELS.get(name, name)} (Spearman {rho:.2f})" if rho is not None and math.isfinite(rho) \
                else f"{LABELS.get(name, name)} (Spearman n/a)"
            ax.plot(np.arange(len(seq)) * step_length_s, seq, line, color=colour, label=label)
        ax.set_title(f"{scenario}, seed {entry['seed']}", fontsize=9)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("style value")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def scripted_encoding(path: Path, encoding: dict, scenarios: list[str]) -> None:
    """(B-iii) mean encoded style per scripted episode against its true aggressiveness."""
    names = list(encoding)
    fig = Figure(figsize=(4.2 * max(1, len(names)), 3.3), dpi=DPI)
    markers = dict(zip(scenarios, "osd^v<>"))
    for k, name in enumerate(names):
        ax = fig.add_subplot(1, max(1, len(names)), k + 1)
        for scenario in scenarios:
            pts = [p for p in encoding[name]["points"] if p["scenario"] == scenario]
            ax.scatter([p["aggressiveness"] for p in pts], [p["mean_encoded"] for p in pts], s=14,
                       marker=markers.get(scenario, "o"), label=scenario, alpha=0.7)
        rho = encoding[name]["pooled"]["rho"]
        ax.set_title(f"{LABELS.get(name, name)} encoder (pooled ρ "
                     f"{'n/a' if rho is None or not math.isfinite(rho) else format(rho, '+.2f')})", fontsize=9)
        ax.set_xlabel("scripted aggressiveness")
        ax.set_ylabel("mean encoded style")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def throttle_brake(path: Path, histograms: dict[str, dict]) -> None:
    """(C) fraction of steps per throttle/brake bin, one panel per method (brake < 0 < throttle)."""
    names = list(histograms)
    cols = min(3, max(1, len(names)))
    rows = math.ceil(len(names) / cols)
    fig = Figure(figsize=(4.0 * cols, 2.8 * rows), dpi=DPI)
    for k, name in enumerate(names):
        h = histograms[name]
        bins = np.asarray(h["bins"])
        centres = (bins[:-1] + bins[1:]) / 2
        ax = fig.add_subplot(rows, cols, k + 1)
        ax.bar(centres, h["fractions"], width=np.diff(bins) * 0.9,
               color=["tab:red" if c < 0 else "tab:green" for c in centres])
        ax.set_title(f"{LABELS.get(name, name)}: brake {100 * h['brake_fraction']:.0f} %, "
                     f"heavy throttle {100 * h['heavy_throttle_fraction']:.0f} %", fontsize=8)
        ax.set_xlim(-1, 1)
        ax.set_xlabel("brake (−)  /  throttle (+)", fontsize=8)
        ax.set_ylabel("fraction of steps", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path)


def completion(path: Path, safety: dict, scenarios: list[str]) -> None:
    """(C) Average Completion Rate per method (bar: strict, all episodes, ± std; outline: lenient; dots: per scenario)."""
    entries = [(name, e) for name, e in safety["methods"].items()] + [("expert", safety["expert"])]
    fig = Figure(figsize=(1.4 * len(entries) + 2.5, 3.4), dpi=DPI)
    ax = fig.add_subplot(1, 1, 1)
    for k, (name, entry) in enumerate(entries):
        overall = entry["overall"]
        if overall["mean_pct"] is None:
            continue
        if overall.get("lenient_mean_pct") is not None:
            ax.bar(k, overall["lenient_mean_pct"], fill=False, edgecolor="0.4", linestyle="--",
                   label="lenient" if k == 0 else None)
        ax.bar(k, overall["mean_pct"], yerr=overall["std_pct"], capsize=4, color=METHOD_COLOURS.get(name), alpha=0.8,
               label="strict" if k == 0 else None)
        for j, scenario in enumerate(scenarios):
            b = entry["by_scenario"][scenario]
            if b["mean_pct"] is not None:
                ax.plot(k + (j - (len(scenarios) - 1) / 2) * 0.15, b["mean_pct"], "k.", markersize=5)
    ax.set_xticks(range(len(entries)), [LABELS.get(n, n).split(" (")[0] for n, _ in entries], fontsize=8,
                  rotation=15)
    ax.set_ylabel("Average Completion Rate (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
