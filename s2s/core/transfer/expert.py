"""Non-learned ceilings for a deployment: what a classical controller attains on the same car, track, ice,
loop and metrics as a policy (``s2s deploy --controller expert|expert-privileged``).

    expert             pure-pursuit steering on the centre-line and a PI speed loop on the reference speed
    expert-privileged  the same, but it knows the grip of the whole track (the simulator's surface map): its
                       speed target is the reference capped by the profile the grip allows, so it brakes on
                       asphalt before a patch and crawls across it

If the privileged expert cannot complete a lap, the protocol (reference speed, patch grip, length or
placement) asks for more than the car can do, and no policy should be blamed for failing it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from s2s.core.config import Config, option
from s2s.core.sim.interface import VehicleState
from s2s.core.sim.surface import SurfaceMap
from s2s.core.sim.vehicle import VehicleParams
from s2s.core.track.speed import SpeedProfileConfig, speed_profile
from s2s.core.tracking.limits import MAX_LAG_S, MIN_LAG_M
from s2s.core.transfer.reference import LapReference, Pace

EXPERTS = ("expert", "expert-privileged")


@dataclass(frozen=True)
class ExpertConfig(Config):
    """Gains of the ceiling controllers."""

    lookahead_s: float = option(0.7, "Pure-pursuit lookahead: the steering aims at the centre-line point this "
                                     "many seconds of the car's speed ahead.", gt=0, le=5)
    min_lookahead_m: float = option(8.0, "Shortest lookahead distance (m), for low speeds.", gt=0)
    yaw_rate_gain: float = option(0.1, "Road-wheel angle (rad) per rad/s of yaw rate short of the pursuit "
                                       "arc's (v·κ − ω): counter-steers a car that starts to rotate.", ge=0)
    speed_preview_s: float = option(0.5, "The speed target is the reference this far ahead (s), so braking "
                                         "starts before the corner.", ge=0, le=5)
    speed_gain: float = option(0.5, "Pedal per m/s of speed error.", gt=0)
    speed_integral: float = option(0.05, "Pedal per m of accumulated speed error (the integral of m/s over s).",
                                   ge=0)


class ExpertController:
    """Pure pursuit + PI speed; with ``surface`` it is privileged (see the module doc).

    ``act`` takes the car's state, the reference waypoints ``[K, 4]`` (conventions.REFERENCE, world frame;
    unused: the expert reads the track itself) and the car's unwrapped arc length ``s`` (m), and returns the
    command ``[2]`` (conventions.ACTION: τ, δ in [-1, 1])."""

    waypoints = 1

    def __init__(self, reference: LapReference, car: VehicleParams, dt: float, cfg: ExpertConfig,
                 surface: SurfaceMap | None = None, speed: SpeedProfileConfig | None = None):
        self.cfg, self.car, self.dt = cfg, car, dt
        self.pace = Pace(MAX_LAG_S, MIN_LAG_M)  # its commands ignore the waypoints; their lag is only traced
        self.track = reference.track
        self.target = reference if surface is None else \
            LapReference(self.track, grip_capped_speed(reference, surface, speed or SpeedProfileConfig()))
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def act(self, state: VehicleState, ref: np.ndarray, s: float) -> np.ndarray:
        cfg = self.cfg
        lookahead = max(cfg.min_lookahead_m, cfg.lookahead_s * state.speed)
        aim = self._aim_point(s + lookahead) - np.array([state.x, state.y])
        cos, sin = math.cos(state.yaw), math.sin(state.yaw)
        ahead, left = cos * aim[0] + sin * aim[1], -sin * aim[0] + cos * aim[1]
        curvature = 2.0 * left / max(ahead**2 + left**2, 1e-6)
        steer = math.atan(self.car.wheelbase_m * curvature) + \
            cfg.yaw_rate_gain * (curvature * state.vx - state.yaw_rate)
        delta = steer / self.car.max_steer_rad
        target = float(self.target.speed(self.target.s_after(s, np.array([cfg.speed_preview_s]))[0]))
        error = target - state.vx
        self.integral = float(np.clip(self.integral + error * self.dt, -1.0 / max(cfg.speed_integral, 1e-9),
                                      1.0 / max(cfg.speed_integral, 1e-9)))
        tau = cfg.speed_gain * error + cfg.speed_integral * self.integral
        return np.clip(np.array([tau, delta]), -1.0, 1.0)

    def _aim_point(self, s: float) -> np.ndarray:
        """``[2]`` world point (m) at arc length ``s``; past an open track's end, along its last heading (so
        the lookahead never shrinks to nothing at the finish)."""
        track = self.track
        if track.closed or s <= track.length:
            return track.position(s)
        yaw = float(track.heading(track.length))
        return track.position(track.length) + (s - track.length) * np.array([math.cos(yaw), math.sin(yaw)])


def grip_capped_speed(reference: LapReference, surface: SurfaceMap, cfg: SpeedProfileConfig) -> np.ndarray:
    """``[N]`` speed target (m/s) at each centre-line point: the reference, capped by the profile computed
    with the surface map's grip along the centre-line wherever that grip lowers the profile.

    Away from low-grip patches (beyond braking distance) the cap does not apply, so the privileged expert
    drives the reference — also a track's own recorded speeds; before and on a patch it drives what the grip
    allows, a profile that respects the braking limit on the grip it brakes on."""
    track = reference.track
    mu = np.array([surface.grip_at(float(x), float(y))[1].mu for x, y in track.xy])
    with_grip = speed_profile(track, cfg, mu=np.minimum(mu, cfg.mu))
    lowered = with_grip < speed_profile(track, cfg) - 1e-9
    return np.where(lowered, np.minimum(reference.v, with_grip), reference.v)
