"""Human-like longitudinal motion along a path: speed limited by curvature, smooth accelerations within
±4 m/s² (power-limited at speed), optional stops with a dwell, sampled at the scene rate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2s.core.scenes.roads import Path

# Everyday driving, well inside what the car can do (it reaches ~4.5 m/s² from rest, ~1.5 m/s² at 35 m/s):
# a reference the car cannot keep up with teaches nothing.
MAX_ACCEL, MAX_DECEL = 2.5, 4.0  # m/s²
POWER_PER_MASS = 30.0  # W/kg: above 12 m/s acceleration is power-limited, a ≤ P / (m·v)
MAX_JERK = 6.0  # m/s³
RESPONSE_S = 1.2  # time constant of the speed controller


@dataclass(frozen=True)
class Drive:
    """How one vehicle drives its path: cruise speed, comfort limits and where it stops."""

    start_s: float  # m along the path at step 0
    start_speed: float  # m/s
    cruise: float  # m/s
    lateral_accel: float = 3.0  # m/s², sets the speed in curves: v ≤ sqrt(a_lat / |κ|)
    braking: float = 2.5  # m/s² planned in the backward pass (the controller may use up to MAX_DECEL)
    stop_s: float | None = None  # m along the path of a stop line
    dwell_s: float = 0.0  # s stopped there before moving on


def speed_cap(path: Path, drive: Drive, stop: bool) -> np.ndarray:
    """``[P]`` highest speed (m/s) at each path point: curvature limit and cruise, braked backwards for the
    curves ahead, for the path's end and (if ``stop``) for the stop line."""
    kappa = np.abs(_smooth(path.curvature, 9))
    cap = np.minimum(drive.cruise, np.sqrt(drive.lateral_accel / np.maximum(kappa, 1e-6)))
    cap[-1] = 0.0
    if stop and drive.stop_s is not None:
        cap[np.searchsorted(path.s, drive.stop_s):] = 0.0
    # Backward pass in v²: v_i² ≤ v_j² + 2·b·(s_j − s_i) for every j ahead, a reversed running minimum.
    reach = cap**2 + 2 * drive.braking * path.s
    return np.sqrt(np.maximum(np.minimum.accumulate(reach[::-1])[::-1] - 2 * drive.braking * path.s, 0.0))


def drive_along(path: Path, drive: Drive, steps: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Arc length ``[T]`` (m) and speed ``[T]`` (m/s) of a vehicle following ``drive`` for ``steps`` steps."""
    caps = {True: speed_cap(path, drive, True), False: speed_cap(path, drive, False)}
    s, v, a = drive.start_s, drive.start_speed, 0.0
    stopped_for = 0.0 if drive.stop_s is not None else None
    out_s, out_v = np.empty(steps), np.empty(steps)
    for t in range(steps):
        out_s[t], out_v[t] = s, v
        waiting = stopped_for is not None and stopped_for < drive.dwell_s
        if waiting and v < 0.2 and drive.stop_s is not None and s > drive.stop_s - 4.0:
            stopped_for += dt
        target = np.interp(s + v * dt, path.s, caps[waiting])
        wanted = np.clip((target - v) / RESPONSE_S, -MAX_DECEL, min(MAX_ACCEL, POWER_PER_MASS / max(v, 1.0)))
        if target < v - 0.5:  # braking for a cap ahead may use the full deceleration at once
            wanted = np.clip((target - v) / (2 * dt), -MAX_DECEL, 0.0)
        a = float(np.clip(wanted, a - MAX_JERK * dt, a + MAX_JERK * dt))
        v_next = max(0.0, v + a * dt)
        s = min(s + 0.5 * (v + v_next) * dt, path.length)
        v = v_next if s < path.length else 0.0
    return out_s, out_v


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    kernel = np.ones(width) / width
    return np.convolve(np.pad(x, width // 2, mode="edge"), kernel, mode="valid")
