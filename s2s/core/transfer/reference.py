"""The reference a policy tracks on a track: the centre-line driven at the reference speed profile.

The observation is a *lookahead* reference (paper §Policy Evaluation: "a lookahead-based reference
trajectory extracted … at each timestep"): the next K points one control period apart along the profile,
i.e. where a car on the reference would be 0.1 s, 0.2 s, … later. Where they start is the
:class:`ReferenceClock`'s choice: at the car's own projection onto the centre-line (the default: a reference
that never runs away from the car), or on the reference's own schedule (as in training, where they are the
log's next steps in time, so a car that falls behind its log sees them run ahead; docs/deploy.md#waypoints
has what each does to a deployment).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from s2s.core.errors import ConfigError
from s2s.core.track.track import Track
from s2s.core.tracking.limits import MAX_LAG_S, MIN_LAG_M

# Where a run's waypoints start (docs/deploy.md#waypoints): the car's projection, or the reference's own schedule.
PROJECTION, SCHEDULE = "projection", "schedule"
WAYPOINT_CLOCKS = (PROJECTION, SCHEDULE)


class LapReference:
    """``track`` with reference speeds ``v [N]`` (m/s) as a time-parameterised path."""

    def __init__(self, track: Track, v: np.ndarray):
        self.track = track
        self.v = np.asarray(v, dtype=np.float64)
        loop = np.concatenate([self.v, self.v[:1]]) if track.closed else self.v
        dt = np.diff(track.s) * 0.5 * (1.0 / loop[:-1] + 1.0 / loop[1:])
        self.time = np.concatenate([[0.0], np.cumsum(dt)])  # time on the reference at each s (s)

    @property
    def lap_time(self) -> float:
        return float(self.time[-1])

    def s_after(self, s: float, seconds: np.ndarray) -> np.ndarray:
        """Arc length (m, unwrapped past the line for a closed track) reached ``seconds`` after passing ``s``."""
        track, laps = self.track, np.floor(s / self.track.length) if self.track.closed else 0.0
        local = float(track.wrap(s))
        t = np.interp(local, track.s, self.time) + np.asarray(seconds, dtype=np.float64)
        if not track.closed:
            return np.interp(np.minimum(t, self.lap_time), self.time, track.s)
        whole, frac = np.divmod(t, self.lap_time)
        return (laps + whole) * track.length + np.interp(frac, self.time, track.s)

    def waypoints(self, s: float, count: int, dt: float) -> np.ndarray:
        """``[count, 4]`` reference points (conventions.REFERENCE: x, y, yaw, speed; world frame) at
        ``dt, 2·dt, …`` seconds after the reference passes ``s`` (m)."""
        ahead = self.s_after(s, dt * np.arange(1, count + 1))
        xy = self.track.position(ahead)
        return np.column_stack([xy, self.track.heading(ahead), self.speed(ahead)])

    def speed(self, s: np.ndarray | float) -> np.ndarray:
        return self.track.sample(self.v, s)


@dataclass(frozen=True)
class Pace:
    """How far behind the reference's schedule a car may fall before the schedule waits for it: the lag at
    which the learned env calls a car diverged (``rl.env.EnvSettings``: ``max_lag_s`` seconds at the
    reference speed, at least ``min_lag_m`` metres), so a policy never sees a lag its training did not."""

    max_lag_s: float
    min_lag_m: float

    @classmethod
    def of_policy(cls, info: dict[str, Any], source: str) -> Pace:
        """The lag limit a policy bundle's ``info`` records it trained under (``env.max_lag_s``,
        ``env.min_lag_m``; the learned env's defaults where absent). Read here, not through
        ``rl.env.EnvSettings``, so that a deployment's workers never load torchrl."""
        env = info.get("env", {})
        env = env if isinstance(env, dict) else {}
        values = []
        for key, default in (("max_lag_s", MAX_LAG_S), ("min_lag_m", MIN_LAG_M)):
            value = env.get(key, default)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value <= 0:
                raise ConfigError(f"{source}: env.{key} = {value!r}: expected a positive number")
            values.append(float(value))
        return cls(*values)


class ReferenceClock:
    """Where the waypoints start, as an unwrapped arc length ``s`` (m) on ``reference``.

    ``pace`` None: at the car's projection after every step (``projection``). Otherwise the reference's own
    position in time (``schedule``): from the start it advances one control period ``dt`` along the speed
    profile per step, whatever the car does, except that it waits for a car more than ``pace``'s lag behind.
    """

    def __init__(self, reference: LapReference, start_s: float, dt: float, pace: Pace | None):
        self.reference, self.dt, self.pace = reference, dt, pace
        self.s = start_s

    def lag(self, car_s: float) -> float:
        """How far the car at ``car_s`` (m) is behind the clock (m; negative: ahead of it)."""
        return self.s - car_s

    def advance(self, car_s: float) -> None:
        """One control step on, with the car now at unwrapped arc length ``car_s`` (m)."""
        if self.pace is None:
            self.s = car_s
            return
        s = float(self.reference.s_after(self.s, np.array([self.dt]))[0])
        limit = max(self.pace.max_lag_s * float(self.reference.speed(s)), self.pace.min_lag_m)
        self.s = max(self.s, min(s, car_s + limit))  # waits for the car, never runs back
