"""Thumbnail grids of maps (matplotlib): the road, the junction areas, the ego's route, spawn and goal."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

ROAD_COLOUR = "#b9b9b9"
ROUTE_COLOUR = "#e07b00"


def draw_map(ax, roadmap, title: str) -> None:
    """One map on a matplotlib axis, north up, metres equal in x and y."""
    from matplotlib.patches import Polygon

    for lane in roadmap.lanes.values():
        left, right = lane.line.offset(lane.width / 2), lane.line.offset(-lane.width / 2)
        ax.add_patch(Polygon(np.concatenate([left, right[::-1]]), closed=True, facecolor=ROAD_COLOUR,
                             edgecolor="none", zorder=1))
    for shape in roadmap.junction_shapes:
        ax.add_patch(Polygon(shape, closed=True, facecolor=ROAD_COLOUR, edgecolor="none", zorder=1))
    route = roadmap.reference.sample(np.linspace(roadmap.start_s, roadmap.goal_s, 200))
    ax.plot(route[:, 0], route[:, 1], color=ROUTE_COLOUR, linewidth=2.0, zorder=3)
    x, y, heading = roadmap.spawn_pose()
    ax.annotate("", xy=(x + 12 * math.cos(heading), y + 12 * math.sin(heading)), xytext=(x, y),
                arrowprops={"arrowstyle": "->", "color": "black", "lw": 1.5}, zorder=4)
    ax.plot(*route[-1], marker="*", color="black", markersize=9, zorder=4)
    points = np.concatenate([lane.line.points for lane in roadmap.lanes.values()])
    lo, hi = points.min(axis=0) - 10.0, points.max(axis=0) + 10.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=6.5)


def map_title(scenario) -> str:
    """The map's name and its drawn parameters, wrapped to fit a thumbnail."""
    if not scenario.generated:
        return scenario.name
    items = [f"{k}={v}" for k, v in scenario.generated["parameters"].items()]
    lines, line = [scenario.name], ""
    for item in items:
        if len(line) + len(item) > 48:
            lines.append(line.rstrip(", "))
            line = ""
        line += item + ", "
    lines.append(line.rstrip(", "))
    return "\n".join(lines)


def thumbnail_grid(scenarios: list, out: Path) -> Path:
    """Write a PNG grid of the scenarios' maps to `out` (atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from stage_sumo.files import atomic_write
    from stage_sumo.sim.netbuild import build_network
    from stage_sumo.sim.roadmap import RoadMap

    cols = min(3, len(scenarios)) if len(scenarios) <= 9 else math.ceil(math.sqrt(len(scenarios)))
    rows = math.ceil(len(scenarios) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 5.4 * rows), squeeze=False)
    for ax in axes.flat[len(scenarios):]:
        ax.axis("off")
    for ax, scenario in zip(axes.flat, scenarios):
        draw_map(ax, RoadMap(build_network(scenario), scenario), map_title(scenario))
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return out
