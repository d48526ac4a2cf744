"""A vehicle log from outside s2s as dataset rows: resampled to the control rate, split at gaps into episodes.

The log is read as named columns (:mod:`s2s.core.telemetry.table`: CSV, Parquet or an MCAP topic of JSON
messages; units in the column names). A *stretch* is a run of samples without a gap longer than ``gap_s``.
On each stretch's own samples, a log without a heading takes the direction of travel (held while the car
stands), one without body velocities differentiates the positions and turns them into the body frame, one
without a yaw rate differentiates the heading. The stretch is then cut into episodes of at most
``max_episode_s`` and each laid on a uniform grid ``t_k = t_0 + k·dt`` (dt the control period):

- pose and velocities at ``t_k`` by linear interpolation (the heading unwrapped first);
- the commands held over each step: a command sample holds until the next one, and the row takes its mean
  over ``[t_k, t_k + dt)``: τ = throttle / ``throttle_full`` − brake / ``brake_full``, δ = road-wheel angle /
  ``vehicle.max_steer_rad`` (a hand-wheel angle divided by ``steering_ratio`` first), both clipped to [-1, 1];
- ``steer_rad`` the mapped road-wheel angle at ``t_k``; ``ax``, ``ay`` the change of the world-frame velocity
  over the step, in the body frame at mid-step, so each episode's last grid point only closes the step before;
- ``surface`` from a label column (0 asphalt, 1 ice) or the config's label, ``mu`` the surface's μ in
  ``surface_types``; ``maneuver`` is ``imported``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from s2s.core import conventions as cv
from s2s.core.config import Config, option
from s2s.core.data.dataset import SCHEMA
from s2s.core.sim import SurfaceTypes, VehicleParams
from s2s.core.telemetry.table import TelemetryError, increasing_time, read_columns, resolve

IMPORTED = "imported"  # the maneuver of every imported row
STEERING = ("road-wheel", "steering-wheel", "normalised")
LOG_ROLES = ("time", "x", "y", "yaw", "vx", "vy", "yaw_rate", "throttle", "brake", "steering", "surface")
REQUIRED = ("time", "x", "y", "throttle", "steering")
STANDING_MPS = 0.5  # below this speed the direction of travel is noise: the heading is held

@dataclass(frozen=True)
class LogColumns(Config):
    """Which column of the log holds each quantity; empty = recognised by name (docs/byod.md)."""

    time: str = option("", "Time (s, ms, us, ns; any origin).")
    x: str = option("", "CG position east in a local metric frame (m, km, ft, …).")
    y: str = option("", "CG position north (m, km, ft, …).")
    yaw: str = option("", "Heading, counter-clockwise from +x (rad, deg); absent: the direction of travel.")
    vx: str = option("", "Body-frame forward velocity (m/s, km/h, …); absent: from the positions.")
    vy: str = option("", "Body-frame left velocity; absent: from the positions.")
    yaw_rate: str = option("", "Yaw rate (rad/s, deg/s); absent: from the heading.")
    throttle: str = option("", "Throttle, in its own units (%, 0–1, …; see commands.throttle_full).")
    brake: str = option("", "Brake, in its own units (kPa, bar, 0–1, …; see commands.brake_full); absent: none.")
    steering: str = option("", "Steering angle (rad, deg; see commands.steering) or a normalised command.")
    surface: str = option("", "Surface label per sample, 0 asphalt / 1 ice; absent: the config's surface.")


@dataclass(frozen=True)
class CommandMapping(Config):
    """How the log's pedals and steering become τ and δ in [-1, 1]."""

    throttle_full: float = option(1.0, "Throttle column value at full throttle, τ = +1 (100 for a %).", gt=0)
    brake_full: float = option(1.0, "Brake column value at full braking, τ = -1 (e.g. the pressure in kPa).", gt=0)
    steering: str = option("road-wheel", "What the steering column is: road-wheel (the wheels' angle), "
                                         "steering-wheel (the hand wheel's: divided by steering_ratio) or "
                                         "normalised (δ itself, in [-1, 1]).", choices=STEERING)
    steering_ratio: float = option(15.0, "Hand-wheel to road-wheel angle ratio (steering = steering-wheel).", gt=0)


@dataclass(frozen=True)
class Resampling(Config):
    """How a log is cut into episodes and laid on the control grid."""

    gap_s: float = option(0.5, "A longer gap between two samples ends an episode (s).", gt=0)
    min_episode_s: float = option(3.0, "Shorter stretches are dropped (s): too short for a training window.", gt=0)
    max_episode_s: float = option(60.0, "Longer stretches are cut into episodes of this length (s), so that a "
                                        "single long drive still splits into training and validation episodes.",
                                  gt=0)
    surface: str = option("asphalt", "Surface label of every row when the log has no surface column.",
                          choices=cv.SURFACES)
    layout: str = option("asphalt", "The layout column's value: what the log was driven on.",
                         choices=("asphalt", "ice", "mixed"))


def import_log(path: Path, topic: str, columns: LogColumns, commands: CommandMapping, resampling: Resampling,
               vehicle: VehicleParams, surfaces: SurfaceTypes, dt: float, first_episode: int) -> pa.Table:
    """Dataset rows (``SCHEMA``) from one log file; episode ids from ``first_episode``."""
    values = resolve(read_columns(path, topic), {r: getattr(columns, r) for r in LOG_ROLES if getattr(columns, r)},
                     LOG_ROLES, REQUIRED, path, lambda role: f'columns.{role} = "NAME" in the mapping')
    t = increasing_time(values.pop("time"), path)
    gaps = np.flatnonzero(np.diff(t) > resampling.gap_s) + 1
    tables, episode = [], first_episode
    for stretch in np.split(np.arange(len(t)), gaps):
        if len(stretch) < 3:
            continue
        motion = _motion({k: v[stretch] for k, v in values.items()}, t[stretch])
        for piece in _cut(t[stretch], resampling):
            if t[stretch][piece[-1]] - t[stretch][piece[0]] < resampling.min_episode_s:
                continue
            tables.append(_episode({k: v[piece] for k, v in motion.items()}, t[stretch][piece], episode, commands,
                                   resampling, vehicle, surfaces, dt))
            episode += 1
    if not tables:
        raise TelemetryError(f"telemetry {path}: no stretch of at least {resampling.min_episode_s:g} s without a "
                             f"gap longer than {resampling.gap_s:g} s")
    return pa.concat_tables(tables)


def _motion(v: dict[str, np.ndarray], t: np.ndarray) -> dict[str, np.ndarray]:
    """A stretch's samples with heading (rad, unwrapped), body velocities (m/s) and yaw rate (rad/s), each
    taken from the log or derived from its positions (second-order differences on the samples' own times)."""
    out = dict(v)
    world = (np.gradient(v["x"], t, edge_order=2), np.gradient(v["y"], t, edge_order=2))
    out["yaw"] = np.unwrap(v["yaw"]) if "yaw" in v else _course(*world)
    if "vx" not in v:
        out["vx"], out["vy"] = _body(*world, out["yaw"])
    out.setdefault("vy", np.zeros(len(t)))
    if "yaw_rate" not in v:
        out["yaw_rate"] = np.gradient(out["yaw"], t, edge_order=2)
    return out


def _cut(t: np.ndarray, resampling: Resampling) -> list[np.ndarray]:
    """Indices into a stretch's times ``t`` cut into pieces of at most ``max_episode_s``; consecutive pieces
    share their boundary sample, so no step between them is lost."""
    starts = t[0] + resampling.max_episode_s * np.arange(1, int((t[-1] - t[0]) // resampling.max_episode_s) + 1)
    bounds = sorted({0, *np.searchsorted(t, starts).tolist(), len(t) - 1})
    rows = np.arange(len(t))
    return [rows[a:b + 1] for a, b in zip(bounds, bounds[1:])]


def _episode(v: dict[str, np.ndarray], t: np.ndarray, episode: int, commands: CommandMapping,
             resampling: Resampling, vehicle: VehicleParams, surfaces: SurfaceTypes, dt: float) -> pa.Table:
    grid = np.arange(0.0, t[-1] - t[0] + 1e-9, dt) + t[0]
    at = lambda key: np.interp(grid, t, v[key])  # noqa: E731
    held = lambda values: _step_mean(t, values, grid[:-1], dt)  # noqa: E731
    yaw, vx, vy = at("yaw"), at("vx"), at("vy")
    brake = held(v["brake"]) / commands.brake_full if "brake" in v else 0.0
    tau = held(v["throttle"]) / commands.throttle_full - brake
    wheel = v["steering"] / (commands.steering_ratio if commands.steering == "steering-wheel" else 1.0)
    normalised = commands.steering == "normalised"
    delta = held(wheel) / (1.0 if normalised else vehicle.max_steer_rad)
    ax, ay = _accel(vx, vy, yaw, dt)
    surface = (np.interp(grid, t, v["surface"]) >= 0.5).astype(np.int8) if "surface" in v \
        else np.full(len(grid), cv.surface_id(resampling.surface), dtype=np.int8)
    mu = np.array([c.mu for c in surfaces.by_id()])[surface]
    n = len(grid) - 1  # the last grid point only closes the step before it
    return pa.Table.from_pydict({
        "episode": np.full(n, episode, dtype=np.int32), "step": np.arange(n, dtype=np.int32),
        "t": grid[:n] - grid[0], "x": at("x")[:n], "y": at("y")[:n], "yaw": cv.wrap_angle(yaw[:n]),
        "vx": vx[:n], "vy": vy[:n], "yaw_rate": at("yaw_rate")[:n], "tau": np.clip(tau, -1, 1),
        "delta": np.clip(delta, -1, 1),
        "steer_rad": np.interp(grid[:n], t, wheel) * (vehicle.max_steer_rad if normalised else 1.0),
        "ax": ax, "ay": ay, "surface": surface[:n], "mu": mu[:n], "layout": [resampling.layout] * n,
        "maneuver": [IMPORTED] * n,
    }, schema=SCHEMA)


def _step_mean(t: np.ndarray, values: np.ndarray, starts: np.ndarray, dt: float) -> np.ndarray:
    """``[K]`` mean over ``[start, start + dt)`` of the signal that holds each sample ``values [N]`` (taken at
    ``t [N]``) until the next one: the command held over each step."""
    area = np.concatenate([[0.0], np.cumsum(values[:-1] * np.diff(t))])  # ∫ from t[0] to each sample time

    def integral(when: np.ndarray) -> np.ndarray:
        last = np.clip(np.searchsorted(t, when, side="right") - 1, 0, len(t) - 1)
        return area[last] + values[last] * (when - t[last])

    return (integral(starts + dt) - integral(starts)) / dt


def _course(vx_world: np.ndarray, vy_world: np.ndarray) -> np.ndarray:
    """``[N]`` unwrapped direction of travel (rad) from world velocities ``[N]`` (m/s) — the heading of a log
    that has none (no sideslip); held through stretches slower than ``STANDING_MPS``, where it is noise."""
    moving = np.hypot(vx_world, vy_world) >= STANDING_MPS
    if not moving.any():
        return np.zeros(len(vx_world))
    course = np.arctan2(vy_world, vx_world)
    index = np.where(moving, np.arange(len(course)), 0)
    np.maximum.accumulate(index, out=index)  # the last moving sample at or before each one …
    index[: int(np.argmax(moving))] = int(np.argmax(moving))  # … and the first one before the car moves
    return np.unwrap(course[index])


def _body(vx_world: np.ndarray, vy_world: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame velocity ``[K]`` (m/s) turned into the body frame at heading ``yaw [K]`` (rad)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * vx_world + s * vy_world, -s * vx_world + c * vy_world


def _accel(vx: np.ndarray, vy: np.ndarray, yaw: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``[K-1]`` body-frame acceleration over each step (m/s²): the world velocity's change, turned into the
    body frame at mid-step."""
    c, s = np.cos(yaw), np.sin(yaw)
    world = np.stack([c * vx - s * vy, s * vx + c * vy], 1)
    change = np.diff(world, axis=0) / dt
    return _body(change[:, 0], change[:, 1], 0.5 * (yaw[1:] + yaw[:-1]))
