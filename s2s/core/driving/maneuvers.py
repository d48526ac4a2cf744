"""A seeded library of driving maneuvers, each a reference ``(speed, curvature)`` over time.

A maneuver answers ``reference(t, speed)`` with a :class:`Reference` for ``t`` seconds after its start,
or ``None`` once it is over. Curvature κ is 1/m, > 0 turning left. A maneuver may instead fix the pedal
(``tau``), as abrupt braking and launches do. :func:`sample_maneuver` draws the next maneuver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from s2s.core.config import Config, option


@dataclass(frozen=True)
class Reference:
    speed: float  # m/s target
    curvature: float  # 1/m, > 0 left
    tau: float | None = None  # a fixed pedal overrides the speed loop


@dataclass(frozen=True)
class ManeuverConfig(Config):
    """Which maneuvers the driver picks and how hard it drives."""

    weights: tuple[float, ...] = option(
        (3.0, 3.0, 1.0, 1.5, 1.5, 1.5, 1.5, 1.0),
        "Relative odds of cruise, turn, u-turn, highway, abrupt braking, lane change, slalom, launch.")
    min_speed_mps: float = option(3.0, "Lowest cruising speed.", gt=0)
    max_speed_mps: float = option(25.0, "Highest cruising speed off the highway.", gt=0)
    highway_speed_mps: tuple[float, float] = option((25.0, 35.0), "Speed range of highway runs.")
    max_lateral_accel_mps2: float = option(7.0, "Curvature is chosen so v²·κ stays below this (asphalt).", gt=0)

    def validate(self) -> None:
        from s2s.core.errors import ConfigError

        if len(self.weights) != len(MANEUVERS) or min(self.weights) < 0 or sum(self.weights) <= 0:
            raise ConfigError(f"ManeuverConfig.weights = {self.weights}: need {len(MANEUVERS)} non-negative odds")


MANEUVERS = ("cruise", "turn", "u_turn", "highway", "brake", "lane_change", "slalom", "launch")


@dataclass
class Maneuver:
    """A named maneuver: its parameters are drawn once, its reference is a function of time."""

    kind: str
    duration: float
    speed: float
    curvature: float = 0.0
    amplitude: float = 0.0  # lane change: lateral offset (m); slalom: peak curvature (1/m)
    period: float = 1.0  # s
    pedal: float = 0.0  # braking level or launch throttle
    end_speed: float = 0.0  # braking stops below this

    def reference(self, t: float, speed: float) -> Reference | None:
        if t >= self.duration:
            return None
        if self.kind == "brake":
            return None if speed <= self.end_speed else Reference(0.0, 0.0, tau=-self.pedal)
        if self.kind == "launch":
            return None if speed >= self.speed else Reference(self.speed, 0.0, tau=self.pedal)
        if self.kind == "lane_change":
            # y(t) = A/2·(1 − cos(π t/T)): lateral acceleration A/2·(π/T)²·cos(π t/T), curvature = a_y / v².
            a_y = 0.5 * self.amplitude * (math.pi / self.period) ** 2 * math.cos(math.pi * t / self.period)
            return Reference(self.speed, a_y / max(speed, 1.0) ** 2)
        if self.kind == "slalom":
            return Reference(self.speed, self.amplitude * math.sin(2 * math.pi * t / self.period))
        return Reference(self.speed, self.curvature)


def sample_maneuver(rng: np.random.Generator, cfg: ManeuverConfig, speed: float, grip: float) -> Maneuver:
    """Draw the next maneuver; ``grip`` (≈ μ under the car) scales speeds and curvatures down on ice."""
    kind = MANEUVERS[rng.choice(len(MANEUVERS), p=np.asarray(cfg.weights) / sum(cfg.weights))]
    slow = math.sqrt(max(grip, 0.1))  # lateral capacity scales with μ: speed with √μ
    a_max = cfg.max_lateral_accel_mps2 * max(grip, 0.1)
    v = float(rng.uniform(cfg.min_speed_mps, cfg.max_speed_mps)) * slow
    side = 1.0 if rng.random() < 0.5 else -1.0
    if kind == "cruise":
        return Maneuver(kind, float(rng.uniform(4, 12)), v, curvature=side * float(rng.uniform(0, 0.5 * a_max)) / v**2)
    if kind == "turn":
        radius = max(v * v / a_max, float(rng.uniform(8, 120)))
        angle = float(rng.uniform(math.pi / 4, math.pi))
        return Maneuver(kind, angle * radius / v, v, curvature=side / radius)
    if kind == "u_turn":
        v = float(rng.uniform(4, 9)) * slow
        radius = max(v * v / a_max, float(rng.uniform(5.5, 12)))
        return Maneuver(kind, math.pi * radius / v, v, curvature=side / radius)
    if kind == "highway":
        v = float(rng.uniform(*cfg.highway_speed_mps)) * slow
        return Maneuver(kind, float(rng.uniform(10, 25)), v, curvature=side * float(rng.uniform(0, 1 / 600)))
    if kind == "brake":
        return Maneuver(kind, 15.0, speed, pedal=float(rng.uniform(0.4, 1.0)), end_speed=float(rng.uniform(0, 8)))
    if kind == "lane_change":
        period = float(rng.uniform(2.5, 5.0))
        return Maneuver(kind, period, v, amplitude=side * float(rng.uniform(2.5, 4.0)), period=period)
    if kind == "slalom":
        period = float(rng.uniform(2.0, 5.0))
        return Maneuver(kind, period * int(rng.integers(2, 5)), v,
                        amplitude=float(rng.uniform(0.3, 1.0)) * a_max / v**2, period=period)
    return Maneuver("launch", 15.0, max(v, speed + 5), pedal=float(rng.uniform(0.6, 1.0)))
