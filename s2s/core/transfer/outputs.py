"""What a deployment writes: the per-step Parquet trace, the MCAP log and the PNG of the driven paths.

MCAP topics, beyond the raw log's (:mod:`s2s.core.data.mcap_log`: ``/vehicle/state`` at the physics rate,
``/vehicle/pose`` and ``/tf``, ``/surface`` with the ice patches, ``/episode`` marking each run's start and
end):

| topic | schema | rate |
|---|---|---|
| ``/track`` | ``foxglove.SceneUpdate`` — centre-line and edges | once |
| ``/deploy/step`` | ``s2s.DeployStep`` — one trace row: Frenet s, d, waypoint, errors, action, latency | 10 Hz |

Log time runs on across runs (each run starts one second after the previous one ended), so a player shows
the runs one after another.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from s2s.core.data.mcap_log import SCHEMAS, RawLogWriter
from s2s.core.sim.surface import SurfaceMap
from s2s.core.track.ice import IceSite
from s2s.core.track.track import Track
from s2s.core.transfer.lap import LapResult

STEP_SCHEMA = {"title": "s2s.DeployStep", "type": "object",
               "description": "One control step of a deployment run (SI units; see docs/deploy.md).",
               "properties": {"run": {"type": "integer"}, "surface": {"type": "integer"}}}
GAP_NS = 1_000_000_000
EXTRA_TOPICS = {"/track": ("foxglove.SceneUpdate", SCHEMAS["foxglove.SceneUpdate"]),
                "/deploy/step": ("s2s.DeployStep", STEP_SCHEMA)}


def trace_table(results: list[LapResult]) -> pa.Table:
    """All runs' steps: ``run``, ``step`` and every trace column (see :func:`s2s.core.transfer.lap.run_lap`);
    a value that is not defined (``steer_d1`` at a run's first step) is null."""
    columns: dict[str, list] = {"run": [], "step": []}
    for run, result in enumerate(results):
        steps = len(result.trace["t"])
        columns["run"].extend([run] * steps)
        columns["step"].extend(range(steps))
        for key, values in result.trace.items():
            columns.setdefault(key, []).extend(values)
    types = {"run": pa.int32(), "step": pa.int32(), "surface": pa.int8()}
    # NaN (the first step's steer change, which has no previous command) is stored as null.
    return pa.table({k: pa.array(v, type=types.get(k, pa.float64()), from_pandas=True) for k, v in columns.items()})


def runs_table(runs: list[dict]) -> pa.Table:
    """``runs.parquet``: one row per run; ``run`` int32 as in the trace, ``outcome`` a string, every other
    column float64 with null where the value is missing (a lap time of a run that did not finish), never NaN."""
    columns = {key: [row[key] for row in runs] for key in (runs[0] if runs else {})}
    types = {"run": pa.int32(), "outcome": pa.string()}
    return pa.table({k: pa.array(v, type=types.get(k, pa.float64()), from_pandas=True) for k, v in columns.items()})


class DeployLog:
    """The deployment's MCAP file: open it, ``write_run`` each run in turn, ``finish``."""

    def __init__(self, path: Path, metadata: dict[str, str], track: Track, surface: SurfaceMap):
        self._writer = RawLogWriter(path, metadata, EXTRA_TOPICS)
        self._offset_ns = 0
        self._last_ns = 0
        self._writer.write_lines("/track", 0, [
            ("centre-line", track.xy.tolist(), track.closed, (0.8, 0.8, 0.8, 1.0), {}),
            ("left-edge", track.edge(+1).tolist(), track.closed, (1.0, 1.0, 1.0, 1.0), {}),
            ("right-edge", track.edge(-1).tolist(), track.closed, (1.0, 1.0, 1.0, 1.0), {})], thickness=0.3)
        self._writer.write_surface(0, surface.to_json()["patches"])

    def write_run(self, run: int, steps: list[tuple[list, dict]], outcome: str) -> None:
        """A whole run, after the one before it: each control step's physics states and trace row, then how
        it ended."""
        self._offset_ns = self._last_ns + (GAP_NS if run else 0)
        self._writer.write("/episode", self._offset_ns, {"episode": run, "event": "start", "layout": "deploy"})
        for states, row in steps:
            for state in states:
                self._writer.write_state(self._time(state.t), run, state)
            last = states[-1]
            self._writer.write_pose(self._time(last.t), last)
            self._writer.write("/deploy/step", self._time(last.t), {"run": run, **row})
        self._writer.write("/episode", self._last_ns, {"episode": run, "event": "end", "reason": outcome})
        self._writer.flush()

    def finish(self) -> None:
        self._writer.finish()

    def abandon(self) -> None:
        self._writer.abandon()

    def _time(self, t: float) -> int:
        self._last_ns = self._offset_ns + int(round(t * 1e9))
        return self._last_ns


def plot_paths(track: Track, sites: list[IceSite], surface: SurfaceMap, results: list[LapResult], title: str,
               out: Path) -> None:
    """PNG: the track (edges, centre-line, start line, corner numbers), the ice patches, every run's driven
    path, and a cross where a run lost control."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 8))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    close = (lambda a: np.vstack([a, a[:1]])) if track.closed else (lambda a: a)
    for side in (+1, -1):
        edge = close(track.edge(side))
        ax.plot(edge[:, 0], edge[:, 1], color="0.35", lw=1.0)
    centre = close(track.xy)
    ax.plot(centre[:, 0], centre[:, 1], color="0.7", lw=0.6, ls="--")
    for patch in surface.patches:
        ice = patch.surface == 1
        ax.fill(patch.polygon[:, 0], patch.polygon[:, 1], color="tab:blue", alpha=0.55 if ice else 0.25, lw=0)
    colours = [f"C{i % 10}" for i in range(len(results))]
    for run, (result, colour) in enumerate(zip(results, colours)):
        ax.plot(result.trace["x"], result.trace["y"], color=colour, lw=0.9, alpha=0.85,
                label=f"run {run}: {result.outcome}")
        if result.outcome != "lap":
            ax.plot(result.trace["x"][-1], result.trace["y"][-1], "x", color="red", ms=10, mew=2)
    _mark_start_and_turns(ax, track)
    for site in sites:
        x, y = track.position((site.s0 + site.s1) / 2)
        ax.annotate(f"ice {site.index + 1}", (x, y), xytext=(6, -12), textcoords="offset points", color="tab:blue",
                    fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title, fontsize=10)
    if results:
        ax.legend(loc="best", fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def _mark_start_and_turns(ax, track: Track) -> None:  # noqa: ANN001
    p0, yaw = track.position(0.0), track.heading(0.0)
    normal = np.array([-np.sin(yaw), np.cos(yaw)])
    line = np.stack([p0 - normal * track.w_right[0], p0 + normal * track.w_left[0]])
    ax.plot(line[:, 0], line[:, 1], color="black", lw=2.5)
    for k, turn in enumerate(track.turns(), start=1):
        x, y = track.position(turn.apex_m)
        ax.annotate(f"T{k}", (x, y), xytext=(8, 8), textcoords="offset points", fontsize=9, weight="bold")
