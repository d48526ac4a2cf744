"""The reference a policy tracks on a track: the centre-line driven at the reference speed profile.

The observation is a *lookahead* reference (paper §Policy Evaluation: "a lookahead-based reference
trajectory extracted … at each timestep"): from the car's projection onto the centre-line, the next K
points one control period apart along the profile, i.e. where a car on the reference, at this point of the
lap, would be 0.1 s, 0.2 s, … later. The policy never sees a reference that ran away from it, exactly as
in training, where its log's next steps are the waypoints.
"""

from __future__ import annotations

import numpy as np

from s2s.core.track.track import Track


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
