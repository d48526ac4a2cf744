"""The simulator interface: what any high-fidelity vehicle simulator offers s2s.

PyBullet implements it (:class:`s2s.core.sim.pybullet_car.PyBulletCar`); BeamNG, CARLA or MuJoCo can be added
by implementing :class:`Simulator` — reset to a pose, step one control period, expose the surface map and
the rates. Everything downstream (the driver, the recorders, deployment) talks only to this interface.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from s2s.core.config import Config, option
from s2s.core.errors import ConfigError
from s2s.core.sim.surface import SurfaceMap
from s2s.core.sim.vehicle import VehicleParams


@dataclass(frozen=True)
class Rates(Config):
    """Physics and control rates; the control input is held for ``substeps`` physics steps."""

    physics_hz: int = option(200, "Physics (and raw log) rate, Hz.", ge=50, le=2000)
    control_hz: int = option(10, "Control (and dataset) rate, Hz.", ge=1, le=100)

    def validate(self) -> None:
        if self.physics_hz % self.control_hz:
            raise ConfigError(f"Rates.physics_hz = {self.physics_hz}: must be a multiple of control_hz "
                              f"({self.control_hz})")

    @property
    def substeps(self) -> int:
        return self.physics_hz // self.control_hz

    @property
    def physics_dt(self) -> float:
        return 1.0 / self.physics_hz

    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_hz


@dataclass(frozen=True)
class WheelState:
    """One wheel at one physics step; corners in order fl, fr, rl, rr."""

    fz: tuple[float, ...]  # N, normal load
    fx: tuple[float, ...]  # N, tyre force along the wheel heading
    fy: tuple[float, ...]  # N, tyre force to the wheel's left
    slip_ratio: tuple[float, ...]  # -
    slip_angle: tuple[float, ...]  # rad
    omega: tuple[float, ...]  # rad/s, spin
    mu: tuple[float, ...]  # peak friction under the wheel
    surface: tuple[int, ...]  # surface id under the wheel


@dataclass(frozen=True)
class VehicleState:
    """The car at one physics step. Pose in the world frame; velocities, rates and accelerations in the
    body frame (x forward, y left); SI units; yaw wrapped to [-π, π)."""

    t: float  # s since reset
    x: float
    y: float
    z: float
    roll: float
    pitch: float
    yaw: float
    vx: float
    vy: float
    vz: float
    roll_rate: float
    pitch_rate: float
    yaw_rate: float
    ax: float  # m/s², body-frame acceleration over the last physics step
    ay: float
    tau: float  # the command held during the step that ended here
    delta: float
    steer_rad: float  # mean road-wheel angle, rad
    surface: int  # surface id under the CG
    wheels: WheelState

    def state(self) -> np.ndarray:
        """``[x, y, yaw, vx, vy, yaw_rate]`` (conventions.STATE), float64."""
        return np.array([self.x, self.y, self.yaw, self.vx, self.vy, self.yaw_rate])

    @property
    def speed(self) -> float:
        return float(np.hypot(self.vx, self.vy))


class Simulator(abc.ABC):
    """A high-fidelity vehicle simulator stepped at ``rates.control_hz`` with ``rates.substeps`` physics steps."""

    rates: Rates
    surface_map: SurfaceMap
    params: VehicleParams  # the car's geometry and limits (wheelbase, maximum steering angle, …)

    @abc.abstractmethod
    def reset(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, speed: float = 0.0) -> VehicleState:
        """Place the car at a world pose (m, m, rad) rolling straight at ``speed`` (m/s); time restarts at 0."""

    @abc.abstractmethod
    def step(self, tau: float, delta: float) -> VehicleState:
        """Hold ``[tau, delta]`` (each clipped to [-1, 1]) for one control period; return the final state.

        The states of every physics step of that period are in :attr:`substeps` afterwards.
        """

    @property
    @abc.abstractmethod
    def substeps(self) -> list[VehicleState]:
        """The physics-rate states of the last control period, oldest first."""

    @property
    @abc.abstractmethod
    def state(self) -> VehicleState:
        """The current state (after the last reset or step)."""

    @property
    def faulted(self) -> bool:
        """Whether the last step failed numerically (a learned model's prediction; never a physics engine's)."""
        return False

    def close(self) -> None:
        """Release the simulator's resources."""
