"""A human-like tracking controller: speed loop on the pedal, feed-forward plus yaw-rate feedback on the
steering, with smooth random excitation (Ornstein–Uhlenbeck noise) on both."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from s2s.core.config import Config, option
from s2s.core.driving.maneuvers import Reference


@dataclass(frozen=True)
class ControllerConfig(Config):
    """Gains and excitation of the data-collection driver."""

    speed_gain: float = option(0.35, "Pedal per m/s of speed error.", gt=0)
    yaw_rate_gain: float = option(0.25, "Road-wheel angle (rad) per rad/s of yaw-rate error.", ge=0)
    tau_noise: float = option(0.12, "Stationary std of the pedal excitation.", ge=0)
    delta_noise: float = option(0.04, "Stationary std of the steering excitation.", ge=0)
    noise_time_s: float = option(0.8, "Correlation time of the excitation.", gt=0)


class TrackingDriver:
    """Turns a :class:`Reference` into a command ``(tau, delta)`` in [-1, 1]² at the control rate."""

    def __init__(self, cfg: ControllerConfig, wheelbase_m: float, max_steer_rad: float, dt: float,
                 rng: np.random.Generator):
        self.cfg, self.wheelbase, self.max_steer, self.dt, self.rng = cfg, wheelbase_m, max_steer_rad, dt, rng
        self._noise = np.zeros(2)

    def reset(self) -> None:
        self._noise[:] = 0.0

    def act(self, ref: Reference, vx: float, yaw_rate: float) -> tuple[float, float]:
        """Args: the reference, body-frame speed ``vx`` (m/s) and ``yaw_rate`` (rad/s)."""
        c = self.cfg
        decay = math.exp(-self.dt / c.noise_time_s)
        self._noise = decay * self._noise + math.sqrt(1 - decay**2) * self.rng.standard_normal(2)
        tau = ref.tau if ref.tau is not None else c.speed_gain * (ref.speed - vx)
        steer = math.atan(self.wheelbase * ref.curvature) + c.yaw_rate_gain * (ref.curvature * vx - yaw_rate)
        tau += c.tau_noise * self._noise[0]
        delta = steer / self.max_steer + c.delta_noise * self._noise[1]
        return float(np.clip(tau, -1.0, 1.0)), float(np.clip(delta, -1.0, 1.0))
