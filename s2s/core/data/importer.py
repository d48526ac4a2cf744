"""A vehicle log from outside s2s as dataset rows: resampled to the control rate, split at gaps into episodes.

The log is read as named columns (:mod:`s2s.core.telemetry.table`: CSV, Parquet or an MCAP topic of JSON
messages; units in the column names). Per episode — a stretch without a gap longer than ``gap_s`` — rows
are laid on a uniform grid ``t_k = t_0 + k·dt`` (dt the control period):

- pose and velocities at ``t_k`` by linear interpolation (heading unwrapped first); a log without a heading
  takes the direction of travel, one without body velocities differentiates the positions and turns them into
  the body frame, one without a yaw rate differentiates the heading;
- the commands "held over the step" at its middle, ``t_k + dt/2``: τ = throttle / ``throttle_full`` −
  brake / ``brake_full``, δ = road-wheel angle / ``vehicle.max_steer_rad`` (a hand-wheel angle divided by
  ``steering_ratio`` first), both clipped to [-1, 1];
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
from s2s.core.telemetry.table import TelemetryError, find_column, read_columns, to_si

IMPORTED = "imported"  # the maneuver of every imported row
STEERING = ("road-wheel", "steering-wheel", "normalised")
# role → (names recognised when the config names no column, kind of unit (None: the column's own units))
ROLES: dict[str, tuple[tuple[str, ...], str | None]] = {
    "time": (("time", "t", "timestamp", "stamp", "log_time"), "time"),
    "x": (("x", "pos_x"), "length"), "y": (("y", "pos_y"), "length"),
    "yaw": (("yaw", "phi", "heading", "psi"), "angle"),
    "vx": (("vx", "v_x"), "speed"), "vy": (("vy", "v_y"), "speed"),
    "yaw_rate": (("yaw_rate", "omega", "r", "yawrate"), "angular rate"),
    "throttle": (("throttle", "throttle_cmd", "throttle_ped_cmd", "accel_pedal"), None),
    "brake": (("brake", "brake_cmd", "brake_ped_cmd", "brake_pressure"), None),
    "steering": (("steering", "delta", "steer", "steering_angle"), "angle"),
    "surface": (("surface",), None),
}
REQUIRED = ("time", "x", "y", "throttle", "steering")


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
    values = _roles(path, topic, columns)
    t = values["time"] - values["time"][0]
    if not np.all(np.diff(t) > 0):
        bad = int(np.argmax(np.diff(t) <= 0)) + 1
        raise TelemetryError(f"log {path}: time is not strictly increasing (sample {bad})")
    gaps = np.flatnonzero(np.diff(t) > resampling.gap_s) + 1
    tables, episode = [], first_episode
    for rows in (piece for stretch in np.split(np.arange(len(t)), gaps) for piece in _cut(stretch, t, resampling)):
        if t[rows[-1]] - t[rows[0]] < resampling.min_episode_s:
            continue
        tables.append(_episode({k: v[rows] for k, v in values.items()}, t[rows], episode, commands, resampling,
                               vehicle, surfaces, dt))
        episode += 1
    if not tables:
        raise TelemetryError(f"log {path}: no stretch of at least {resampling.min_episode_s:g} s without a gap "
                             f"longer than {resampling.gap_s:g} s")
    return pa.concat_tables(tables)


def _cut(rows: np.ndarray, t: np.ndarray, resampling: Resampling) -> list[np.ndarray]:
    """A gap-free stretch of sample indices cut into pieces of at most ``max_episode_s``; consecutive pieces
    share their boundary sample, so no step between them is lost."""
    starts = t[rows[0]] + resampling.max_episode_s * np.arange(1, int((t[rows[-1]] - t[rows[0]]) //
                                                                      resampling.max_episode_s) + 1)
    bounds = [0, *np.searchsorted(t[rows], starts).tolist(), len(rows)]
    return [rows[max(a - 1, 0):b] for a, b in zip(bounds, bounds[1:]) if b > a]


def _roles(path: Path, topic: str, columns: LogColumns) -> dict[str, np.ndarray]:
    """Role → values in SI (commands in their own units), for the roles the log has."""
    table = read_columns(path, topic)
    out = {}
    for role, (names, kind) in ROLES.items():
        named = getattr(columns, role)
        found = (named if named in table else find_column(table, (named,), role, path, mapped=True)) if named \
            else find_column(table, names, role, path)
        if named and found is None:
            raise TelemetryError(f"log {path}: columns.{role} = {named!r}: no such numeric column "
                                 f"(found: {', '.join(table)})")
        if found is not None:
            out[role] = to_si(table[found], kind, found, path)
    missing = [role for role in REQUIRED if role not in out]
    if missing:
        raise TelemetryError(f"log {path}: no {', '.join(missing)} column (found: {', '.join(table)}); name it "
                             f"with columns.{missing[0]} = \"NAME\" in the mapping")
    return out


def _episode(v: dict[str, np.ndarray], t: np.ndarray, episode: int, commands: CommandMapping,
             resampling: Resampling, vehicle: VehicleParams, surfaces: SurfaceTypes, dt: float) -> pa.Table:
    grid = np.arange(0.0, t[-1] - t[0] + 1e-9, dt) + t[0]
    at = lambda key, when=grid: np.interp(when, t, v[key])  # noqa: E731
    x, y = at("x"), at("y")
    yaw = np.interp(grid, t, np.unwrap(v["yaw"])) if "yaw" in v else _course(x, y, dt)
    if "vx" in v:
        vx, vy = at("vx"), at("vy") if "vy" in v else np.zeros(len(grid))
    else:
        vx, vy = _body(np.gradient(x, dt), np.gradient(y, dt), yaw)
    yaw_rate = at("yaw_rate") if "yaw_rate" in v else np.gradient(yaw, dt)
    mid = grid + dt / 2
    tau = at("throttle", mid) / commands.throttle_full - (at("brake", mid) / commands.brake_full if "brake" in v else 0)
    wheel = v["steering"] / (commands.steering_ratio if commands.steering == "steering-wheel" else 1.0)
    delta = np.interp(mid, t, wheel) / (1.0 if commands.steering == "normalised" else vehicle.max_steer_rad)
    steer = np.interp(grid, t, wheel) * (vehicle.max_steer_rad if commands.steering == "normalised" else 1.0)
    ax, ay = _accel(vx, vy, yaw, dt)
    surface = (np.interp(grid, t, v["surface"]) >= 0.5).astype(np.int8) if "surface" in v \
        else np.full(len(grid), cv.surface_id(resampling.surface), dtype=np.int8)
    mu = np.array([c.mu for c in surfaces.by_id()])[surface]
    keep = slice(0, len(grid) - 1)  # the last grid point only closes the step before it
    n = len(grid) - 1
    return pa.Table.from_pydict({
        "episode": np.full(n, episode, dtype=np.int32), "step": np.arange(n, dtype=np.int32),
        "t": grid[keep] - grid[0], "x": x[keep], "y": y[keep], "yaw": cv.wrap_angle(yaw[keep]),
        "vx": vx[keep], "vy": vy[keep], "yaw_rate": yaw_rate[keep], "tau": np.clip(tau[keep], -1, 1),
        "delta": np.clip(delta[keep], -1, 1), "steer_rad": steer[keep], "ax": ax, "ay": ay,
        "surface": surface[keep], "mu": mu[keep], "layout": [resampling.layout] * n, "maneuver": [IMPORTED] * n,
    }, schema=SCHEMA)


def _course(x: np.ndarray, y: np.ndarray, dt: float) -> np.ndarray:
    """``[K]`` unwrapped direction of travel (rad) — the heading of a log that has none (no sideslip)."""
    return np.unwrap(np.arctan2(np.gradient(y, dt), np.gradient(x, dt)))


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
    mid = 0.5 * (yaw[1:] + yaw[:-1])
    return _body(change[:, 0], change[:, 1], mid)
