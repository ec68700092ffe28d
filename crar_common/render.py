"""Top-down pictures of a scene (matplotlib, Agg backend): layout, routes, start, goal, path."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon, Rectangle  # noqa: E402

from crar_common.env.geometry import box_corners  # noqa: E402
from crar_common.env.scene import EpisodeSpec, Scene  # noqa: E402


def draw_scene(ax, scene: Scene, spec: EpisodeSpec | None = None, path: np.ndarray | None = None,
               goal_radius: float = 1.0, ped_positions: np.ndarray | None = None) -> None:
    sx, sy = scene.size
    ax.add_patch(Rectangle((0, 0), sx, sy, fill=False, lw=0.5, ec="k"))
    for o in scene.obstacles:
        if o.kind == "shelf":
            ax.add_patch(Polygon(box_corners(*o.center, o.size[0] / 2, o.size[1] / 2, o.yaw), closed=True,
                                 fill=True, fc="#f2d16b", ec="#b8901c", alpha=0.35, ls="--", lw=0.8))
        boxes, circles = o.footprint()
        color = "#d62728" if o.moving else ("#444444" if o.kind == "wall" else "#7f7f7f")
        for b in boxes:
            ax.add_patch(Polygon(box_corners(*b), closed=True, fc=color, ec="k", lw=0.3))
        for cx, cy, r in circles:
            ax.add_patch(Circle((cx, cy), r, fc=color, ec="k", lw=0.3))
        if o.moving:
            ax.annotate("", xy=(o.center[0] + o.distance * math.cos(o.direction),
                                o.center[1] + o.distance * math.sin(o.direction)),
                        xytext=o.center, arrowprops={"arrowstyle": "->", "color": "#d62728", "lw": 1.0})
    for ped in scene.pedestrians:
        route = np.asarray(ped.route)
        ax.plot(route[:, 0], route[:, 1], ls=":", color="#1f77b4", lw=1.0)
    if ped_positions is not None and len(ped_positions):
        for x, y in ped_positions:
            ax.add_patch(Circle((x, y), 0.3, fc="#1f77b4", ec="k", lw=0.3))
    if spec is not None:
        x, y, yaw = spec.start
        ax.plot([x], [y], "o", color="#2ca02c", ms=7, label="start")
        ax.arrow(x, y, 1.2 * math.cos(yaw), 1.2 * math.sin(yaw), color="#2ca02c", width=0.08)
        ax.add_patch(Circle(spec.goal, goal_radius, fc="none", ec="#9467bd", lw=1.2))
        ax.plot([spec.goal[0]], [spec.goal[1]], "*", color="#9467bd", ms=12, label="goal")
    if path is not None and len(path):
        ax.plot(path[:, 0], path[:, 1], "-", color="#ff7f0e", lw=1.5, label="robot path")
    ax.set_xlim(-0.5, sx + 0.5)
    ax.set_ylim(-0.5, sy + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def render_scene(out: str | Path, scene: Scene, spec: EpisodeSpec | None = None, path: np.ndarray | None = None,
                 title: str | None = None) -> Path:
    sx, sy = scene.size
    fig, ax = plt.subplots(figsize=(6, 6 * sy / sx * 0.9 + 0.6), dpi=110)
    draw_scene(ax, scene, spec, path)
    ax.set_title(title or f"scene {scene.name}")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
