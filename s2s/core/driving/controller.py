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


class Excitation:
    """Smooth random excitation: an Ornstein–Uhlenbeck process per channel with stationary std ``std [C]``
    and correlation time ``time_s``, sampled every ``dt`` seconds."""

    def __init__(self, std: tuple[float, ...], time_s: float, dt: float, rng: np.random.Generator):
        self.std, self.decay, self.rng = np.asarray(std, dtype=np.float64), math.exp(-dt / time_s), rng
        self._state = np.zeros(len(self.std))

    def reset(self) -> None:
        self._state[:] = 0.0

    def __call__(self) -> np.ndarray:
        """The next sample ``[C]`` (the process's state times ``std``)."""
        noise = self.rng.standard_normal(len(self.std))
        self._state = self.decay * self._state + math.sqrt(1 - self.decay**2) * noise
        return self.std * self._state


class TrackingDriver:
    """Turns a :class:`Reference` into a command ``(tau, delta)`` in [-1, 1]² at the control rate."""

    def __init__(self, cfg: ControllerConfig, wheelbase_m: float, max_steer_rad: float, dt: float,
                 rng: np.random.Generator):
        self.cfg, self.wheelbase, self.max_steer = cfg, wheelbase_m, max_steer_rad
        self._excitation = Excitation((cfg.tau_noise, cfg.delta_noise), cfg.noise_time_s, dt, rng)

    def reset(self) -> None:
        self._excitation.reset()

    def act(self, ref: Reference, vx: float, yaw_rate: float) -> tuple[float, float]:
        """Args: the reference, body-frame speed ``vx`` (m/s) and ``yaw_rate`` (rad/s)."""
        c = self.cfg
        noise = self._excitation()
        tau = ref.tau if ref.tau is not None else c.speed_gain * (ref.speed - vx)
        steer = math.atan(self.wheelbase * ref.curvature) + c.yaw_rate_gain * (ref.curvature * vx - yaw_rate)
        tau += noise[0]
        delta = steer / self.max_steer + noise[1]
        return float(np.clip(tau, -1.0, 1.0)), float(np.clip(delta, -1.0, 1.0))
