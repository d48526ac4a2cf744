"""A drive split into laps at a start line.

The start line is a gate: the segment through a point ``start`` (m), across the direction of travel there,
``GATE_HALF_WIDTH_M`` each side. By default ``start`` is where the drive is fastest (a main straight, where a
circuit's start/finish line usually is); a user names another with ``--start X,Y``. A lap runs from one
crossing of the gate, in the direction of travel, to the next; the stretches before the first crossing and
after the last are not laps. Crossing times are interpolated between samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2s.core.telemetry.table import Telemetry, TelemetryError

GATE_HALF_WIDTH_M = 30.0  # how far from the start point a crossing still counts (wider than any track)
MIN_LAP_M = 100.0  # a "lap" shorter than this is the car wandering about the gate, not a lap
MIN_MOVE_M = 0.05  # positions closer than this are the same fix


@dataclass(frozen=True)
class Lap:
    """Lap ``index`` (0-based, in driving order): samples ``first..last`` inclusive lie inside it; ``t0``,
    ``t1`` are the interpolated crossings (s)."""

    index: int
    first: int
    last: int
    t0: float
    t1: float
    length_m: float
    top_speed_mps: float
    mean_speed_mps: float

    @property
    def time_s(self) -> float:
        return self.t1 - self.t0


@dataclass(frozen=True)
class Gate:
    """The start line: a point (m) and the unit direction of travel through it."""

    point: np.ndarray
    direction: np.ndarray


def gate_at(drive: Telemetry, start: tuple[float, float] | None = None) -> Gate:
    """The gate through the sample nearest ``start`` (default: the fastest sample), across the direction from
    the nearest distinct positions before and after it (a logger may repeat a GPS fix)."""
    if start is None:
        index = int(np.argmax(drive.speed))
    else:
        gaps = np.linalg.norm(drive.xy - np.asarray(start, dtype=np.float64), axis=1)
        index = int(np.argmin(gaps))
        if gaps[index] > GATE_HALF_WIDTH_M:
            raise TelemetryError(f"telemetry {drive.source}: --start {start[0]:g},{start[1]:g} is {gaps[index]:.0f} m "
                                 f"from the drive; name a point on it (within {GATE_HALF_WIDTH_M:g} m)")
    moved = np.linalg.norm(drive.xy - drive.xy[index], axis=1) > MIN_MOVE_M
    before, after = np.flatnonzero(moved[:index]), np.flatnonzero(moved[index + 1:]) + index + 1
    if not len(before) and not len(after):
        raise TelemetryError(f"telemetry {drive.source}: the car never moves; there is no lap to find")
    tangent = drive.xy[after[0] if len(after) else index] - drive.xy[before[-1] if len(before) else index]
    return Gate(drive.xy[index].copy(), tangent / float(np.linalg.norm(tangent)))


def split_laps(drive: Telemetry, gate: Gate) -> list[Lap]:
    """Every complete lap of ``drive`` between crossings of ``gate``."""
    along = (drive.xy - gate.point) @ gate.direction
    across = (drive.xy - gate.point) @ np.array([-gate.direction[1], gate.direction[0]])
    crossings = []
    for k in np.flatnonzero((along[:-1] < 0) & (along[1:] >= 0)):
        w = -along[k] / (along[k + 1] - along[k])  # where on the segment k → k + 1 the gate is crossed
        if abs(across[k] + w * (across[k + 1] - across[k])) <= GATE_HALF_WIDTH_M:
            crossings.append((k, w, float(drive.t[k] + w * (drive.t[k + 1] - drive.t[k]))))
    step = np.linalg.norm(np.diff(drive.xy, axis=0), axis=1)
    laps: list[Lap] = []
    for (k0, w0, t0), (k1, w1, t1) in zip(crossings, crossings[1:]):
        # From the first crossing to the second: the rest of segment k0, the whole ones between, part of k1.
        length = float((1 - w0) * step[k0] + step[k0 + 1:k1].sum() + w1 * step[k1])
        if length < MIN_LAP_M:
            continue
        inside = drive.speed[k0 + 1:k1 + 1]
        laps.append(Lap(len(laps), k0 + 1, k1, t0, t1, length, float(inside.max()), length / (t1 - t0)))
    return laps


def choose_lap(laps: list[Lap], drive: Telemetry, number: int | None = None) -> Lap:
    """Lap ``number`` (0-based), or the fastest complete lap."""
    if not laps:
        raise TelemetryError(f"telemetry {drive.source}: no complete lap (the drive never crosses its start line "
                             "twice in the direction of travel); name the start line with --start X,Y")
    if number is None:
        return min(laps, key=lambda lap: lap.time_s)
    if not 0 <= number < len(laps):
        raise TelemetryError(f"telemetry {drive.source}: --lap {number}: the drive has laps 0 to {len(laps) - 1}")
    return laps[number]
