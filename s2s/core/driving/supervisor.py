"""Keeps the driving inside a square arena: steers home near the edge, ends the episode after a spin, an
exit or the episode time limit, and places the car for the next one."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from s2s.core.config import Config, option
from s2s.core.driving.maneuvers import Reference
from s2s.core.sim import VehicleState


@dataclass(frozen=True)
class SupervisorConfig(Config):
    """Arena and episode limits."""

    arena_m: float = option(1000.0, "Side of the square arena centred on the origin.", gt=50)
    margin_m: float = option(120.0, "Inside this distance of the edge, heading outwards, the driver turns home.", gt=0)
    episode_s: float = option(120.0, "Longest episode; then the car is placed anew (truncation).", gt=1)
    spin_sideslip_rad: float = option(1.2, "|sideslip| above this (at > 3 m/s) counts as a spin.", gt=0)
    spin_yaw_rate: float = option(2.0, "|yaw rate| above this (rad/s) counts as a spin.", gt=0)
    start_speed_mps: tuple[float, float] = option((0.0, 20.0), "Range of speeds a new episode starts at.")

    def validate(self) -> None:
        from s2s.core.errors import ConfigError

        if self.margin_m * 2 >= self.arena_m:
            raise ConfigError(f"SupervisorConfig.margin_m = {self.margin_m}: must be under half the arena")


class Supervisor:
    def __init__(self, cfg: SupervisorConfig, rng: np.random.Generator):
        self.cfg, self.rng = cfg, rng

    def end_reason(self, s: VehicleState) -> str | None:
        """Why the episode must end now (``"exit"``, ``"spin"``, ``"time"``), or None."""
        half = self.cfg.arena_m / 2
        if abs(s.x) > half or abs(s.y) > half:
            return "exit"
        sideslip = math.atan2(s.vy, abs(s.vx)) if s.speed > 3.0 else 0.0
        if abs(sideslip) > self.cfg.spin_sideslip_rad or abs(s.yaw_rate) > self.cfg.spin_yaw_rate or s.vx < -1.0:
            return "spin"
        if s.t >= self.cfg.episode_s:
            return "time"
        return None

    def override(self, s: VehicleState, grip: float) -> Reference | None:
        """A turn towards the centre when the car nears the edge heading outwards, else None."""
        half = self.cfg.arena_m / 2 - self.cfg.margin_m
        if abs(s.x) < half and abs(s.y) < half:
            return None
        heading = (math.cos(s.yaw), math.sin(s.yaw))
        if heading[0] * s.x + heading[1] * s.y <= 0:  # already pointing inwards
            return None
        bearing = math.atan2(-s.y, -s.x) - s.yaw  # direction of the centre relative to the heading
        side = 1.0 if math.sin(bearing) >= 0 else -1.0
        speed = min(max(s.vx, 4.0), 14.0 * math.sqrt(max(grip, 0.1)))
        radius = max(25.0, speed * speed / (4.0 * max(grip, 0.1)))
        return Reference(speed, side / radius)

    def start_pose(self) -> tuple[float, float, float, float]:
        """``(x, y, yaw, speed)`` for a new episode, in the inner half of the arena."""
        quarter = self.cfg.arena_m / 4
        x, y = self.rng.uniform(-quarter, quarter, 2)
        heading = float(self.rng.uniform(-math.pi, math.pi))
        return float(x), float(y), heading, float(self.rng.uniform(*self.cfg.start_speed_mps))
