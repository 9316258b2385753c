"""A top-down PNG of a scenario (``hamron scenario show``): matplotlib, no screen needed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hamron import palette
from hamron.sim.layouts import in_use
from hamron.sim.lidar import lidar_points
from hamron.sim.scenario import Scenario
from hamron.sim.simulator import Simulator

ROBOT, HUMAN, OBSTACLE, WALL = (palette.rgb01(c) for c in (palette.ROBOT, palette.HUMAN, palette.OBSTACLE, palette.WALL))


def render_scenario(scenario: Scenario, path: Path, seed: int = 0, lidar: bool = True, samples: int = 1) -> Path:
    """Draw ``samples`` resets of ``scenario`` (drawn with seeds ``seed``, ``seed + 1``, ...) to
    ``path``, side by side: what varies from reset to reset (random entities, a procedural
    layout's walls) shows at a glance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if samples < 1:
        raise ValueError("samples: at least 1")
    cols = min(samples, 4)
    rows = -(-samples // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6 * cols, 6 * rows), dpi=120 if samples == 1 else 80, squeeze=False)
    sim = Simulator(scenario, 1)
    for k, ax in enumerate(axes.flat):
        if k < samples:
            _draw_reset(ax, sim, scenario.name, seed + k, lidar)
        else:
            ax.set_axis_off()
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def _draw_reset(ax, sim: Simulator, name: str, seed: int, lidar: bool) -> None:
    from matplotlib.patches import Circle, Polygon

    st, obs = sim.reset(np.random.default_rng(seed))
    half = sim.half
    ax.set_xlim(-half - 0.3, half + 0.3)
    ax.set_ylim(-half - 0.3, half + 0.3)
    ax.set_aspect("equal")
    ax.set_title(f"{name}  (seed {seed})")
    walls = st.walls[0, : sim.n_walls]
    for w in walls[in_use(walls)]:
        ax.plot([w[0], w[2]], [w[1], w[3]], color=WALL, lw=2)
    for o in st.obstacles[0]:
        ax.add_patch(Circle(o[:2], o[2], color=OBSTACLE))
    for v in sim.polygons(st, 0):  # fixed polygons and boxes, then the random boxes as drawn
        ax.add_patch(Polygon(v, closed=True, color=OBSTACLE))
    if lidar:
        pts = lidar_points(st.robot_pos[0, :1], st.robot_yaw[0, :1], obs.lidar[0, :1].astype(float), sim.ray_angles)[0]
        for p in pts[::3]:
            ax.plot([st.robot_pos[0, 0, 0], p[0]], [st.robot_pos[0, 0, 1], p[1]], color=ROBOT, lw=0.3, alpha=0.5)
    for h in range(sim.H):
        p, g = st.human_pos[0, h], st.human_goal[0, h]
        ax.add_patch(Circle(p, st.human_radius[0, h], color=HUMAN, alpha=0.9))
        ax.annotate("", g, p, arrowprops=dict(arrowstyle="->", color=HUMAN, alpha=0.3, lw=0.8))
    for r in range(sim.R):
        p, g = st.robot_pos[0, r], st.robot_goal[0, r]
        ax.add_patch(Circle(p, st.robot_radius[0, r], color=ROBOT))
        ax.plot(*g, marker="*", color=ROBOT, ms=12)
        if st.plans is None:
            ax.plot([p[0], g[0]], [p[1], g[1]], ls=":", color=ROBOT, lw=0.8)
        else:  # the planned path (SimConfig.planner)
            path = st.plans.path[0, r, : st.plans.count[0, r]]
            ax.plot(path[:, 0], path[:, 1], ls="--", color=ROBOT, lw=1.0)
        ax.text(p[0], p[1], str(r), ha="center", va="center", fontsize=7, color="white")
