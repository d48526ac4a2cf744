"""Scene figures: road edges, logged paths, start boxes and goals, optionally with driven paths on top.

matplotlib is imported inside :func:`render_scenes`, so importing this module costs nothing.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from s2s.core.scenes.scene import Scene

MAX_SCENES = 12
MAX_COLUMNS = 4
GOAL_RADIUS_M = 2.0  # GPUDrive's dist_to_goal_threshold
DPI = 110


def render_scenes(scenes: list[Scene], out: Path, paths: dict | None = None, title: str | None = None) -> None:
    """Write one PNG to ``out`` with a subplot per scene (the first ``MAX_SCENES``), in the scene frame (m).

    Per scene: road edges in grey; each agent's valid logged path (controlled agents in colour, the others
    grey dashed), its length × width box at its first valid step, and its goal (last valid point) as a dashed
    circle of ``GOAL_RADIUS_M``. ``paths`` maps ``(scene_index, agent)`` to driven positions ``[T, 2]`` (m, NaN
    rows are gaps), drawn in black over the log.
    """
    if not scenes:
        raise ValueError("render_scenes needs at least one scene")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    shown = scenes[:MAX_SCENES]
    cols = min(len(shown), MAX_COLUMNS)
    rows = math.ceil(len(shown) / cols)
    # A bare Figure on the Agg canvas: no pyplot, so no global backend switch and no figure registry to leak into.
    fig = Figure(figsize=(4.0 * cols, 4.0 * rows))
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for i, (ax, scene) in enumerate(zip(axes, shown)):
        _draw_scene(ax, scene, {a: p for (s, a), p in (paths or {}).items() if s == i})
    for ax in axes[len(shown):]:
        ax.set_axis_off()
    if len(scenes) > len(shown):
        title = f"{title or 'scenes'} (first {len(shown)} of {len(scenes)})"
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)


def _draw_scene(ax, scene: Scene, driven: dict[int, np.ndarray]) -> None:
    """One scene on ``ax``; ``driven`` maps agent → driven positions ``[T, 2]`` (m)."""
    from matplotlib.collections import LineCollection

    if len(scene.edges):
        ax.add_collection(LineCollection(scene.edges.reshape(-1, 2, 2), colors="0.6", linewidths=1.0))
    colours = iter(f"C{k % 10}" for k in range(scene.agents))
    for a in range(scene.agents):
        if scene.valid[a].any():
            _draw_agent(ax, scene, a, next(colours) if scene.controlled[a] else None)
    for path in driven.values():
        path = np.asarray(path, np.float64)
        ax.plot(path[:, 0], path[:, 1], color="black", linewidth=1.2)
    _frame_vehicles(ax, scene, driven)
    ax.set_title(scene.name + (f" ({', '.join(scene.tags)})" if scene.tags else ""), fontsize=8)
    ax.tick_params(labelsize=7)


def _frame_vehicles(ax, scene: Scene, driven: dict[int, np.ndarray], margin: float = 20.0) -> None:
    """Square view around the vehicles (roads run on for hundreds of metres beyond them)."""
    points = [scene.traj[scene.valid][:, :2], *(np.asarray(p, np.float64) for p in driven.values())]
    points = np.concatenate([p for p in points if len(p)]) if any(len(p) for p in points) else \
        scene.edges.reshape(-1, 2)
    if len(points) == 0:
        return
    centre = (points.min(0) + points.max(0)) / 2
    half = float((points.max(0) - points.min(0)).max()) / 2 + margin
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal", adjustable="box")


def _draw_agent(ax, scene: Scene, agent: int, colour: str | None) -> None:
    """The agent's logged path, start box and goal circle; ``colour`` None draws a replayed agent in grey."""
    from matplotlib.patches import Circle, Polygon

    steps = scene.traj[agent, scene.valid[agent]]
    grey = colour is None
    colour = "0.5" if grey else colour
    ax.plot(steps[:, 0], steps[:, 1], color=colour, linestyle="--" if grey else "-", linewidth=1.0)
    ax.add_patch(Polygon(_box_corners(steps[0, :3], scene.size[agent]), closed=True, facecolor=colour,
                         edgecolor=colour, alpha=0.35 if grey else 0.6))
    ax.add_patch(Circle(steps[-1, :2], GOAL_RADIUS_M, fill=False, edgecolor=colour, linestyle="--", linewidth=0.8))


def _box_corners(pose: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Corners ``[4, 2]`` (m) of a box of ``size`` (length, width) centred at ``pose`` (x, y, yaw)."""
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * (np.asarray(size) / 2.0)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return half @ np.array([[c, s], [-s, c]]) + pose[:2]
