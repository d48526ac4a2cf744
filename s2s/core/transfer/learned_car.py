"""A distilled dynamics model as a :class:`Simulator`: one car stepped the way the learned env steps its cars.

``s2s deploy --sim learned`` drives a policy round any track in the model it trained in, through the
deployment's own loop, reference and metrics. What the policy does there, beside what it does on the
high-fidelity car, separates its own tracking error from the transfer gap (docs/deploy.md).

As in the learned env: the model sees the last ``horizon`` steps (body-frame deltas, velocities, commands)
and the command about to be held; a conditional model sees the surface under the car's centre of gravity
too; a prediction that is not finite or beyond the env's fault limits (dynamics.base) is a fault — the car
stays where it was and :attr:`faulted` is set (the run ends: outcome ``fault``). A car reset at speed has
the history of straight driving at that speed with no command, as the env's cars start with their log's
history and zero throttle. There are no physics substeps: :attr:`substeps` holds the control step's one
state, whose ``ax``, ``ay`` are the change of the body-frame velocities over the step, the wheels carry
only the surface and its nominal μ (what the model is told is its label, not μ), and ``steer_rad`` is the
command's angle.
"""

from __future__ import annotations

import numpy as np
import torch

from s2s.core import conventions as cv
from s2s.core.dynamics.base import MAX_SPEED_MPS, MAX_YAW_RATE, DynamicsModel
from s2s.core.errors import ConfigError
from s2s.core.sim.interface import Rates, Simulator, VehicleState, WheelState
from s2s.core.sim.surface import SurfaceMap
from s2s.core.sim.vehicle import VehicleParams


class LearnedCar(Simulator):
    """``model`` stepping one car of ``params`` (its size and steering limit) on ``surface_map``."""

    def __init__(self, model: DynamicsModel, params: VehicleParams, surface_map: SurfaceMap, rates: Rates):
        if abs(model.spec.dt - rates.control_dt) > 1e-9:
            raise ConfigError(f"dynamics model steps {model.spec.dt} s, but the car is controlled every "
                              f"{rates.control_dt} s")
        self.model, self.params, self.surface_map, self.rates = model, params, surface_map, rates
        self.device = next(iter(model.buffers())).device
        self.reset()

    def reset(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, speed: float = 0.0) -> VehicleState:
        dt = self.rates.control_dt
        self._state = np.array([x, y, cv.wrap_angle(yaw), speed, 0.0, 0.0])  # conventions.STATE
        row = np.zeros(len(cv.HISTORY))
        row[cv.HISTORY.index("dx_b")], row[cv.HISTORY.index("vx")] = speed * dt, speed
        self._history = np.tile(row, (self.model.spec.horizon, 1))  # [H, 11] conventions.HISTORY, oldest first
        self._ticks, self._faulted = 0, False
        self._current = self._vehicle_state(0.0, 0.0, np.zeros(2))
        return self._current

    def step(self, tau: float, delta: float) -> VehicleState:
        action = np.clip(np.array([tau, delta], dtype=np.float64), -1.0, 1.0)  # conventions.ACTION
        surface = self.surface_map.surface_at(float(self._state[cv.X]), float(self._state[cv.Y]))
        with torch.no_grad():
            change = self.model(torch.tensor(self._history[None], dtype=torch.float32, device=self.device),
                                torch.tensor(action[None], dtype=torch.float32, device=self.device),
                                torch.tensor([surface], device=self.device) if self.model.conditional else None)
        change = change[0].double().cpu().numpy()  # [6] conventions.DELTA, body frame at t
        state = np.asarray(cv.apply_body_delta(self._state, change))
        self._faulted = not np.isfinite(state).all() or bool((np.abs(state[[cv.VX, cv.VY]]) > MAX_SPEED_MPS).any()) \
            or abs(state[cv.YAW_RATE]) > MAX_YAW_RATE
        if self._faulted:  # as the learned env does: the car stays where it was, and the run ends (lap: fault)
            state, change = self._state.copy(), np.zeros(6)
        acceleration = change[[cv.VX, cv.VY]] / self.rates.control_dt
        self._history = cv.push_history(self._history, change, state[cv.BODY_VELOCITY], action)
        self._state, self._ticks = state, self._ticks + 1
        self._current = self._vehicle_state(float(action[cv.TAU]), float(action[cv.STEER]), acceleration)
        return self._current

    @property
    def substeps(self) -> list[VehicleState]:
        return [self._current]

    @property
    def faulted(self) -> bool:
        return self._faulted

    @property
    def state(self) -> VehicleState:
        return self._current

    def _vehicle_state(self, tau: float, delta: float, acceleration: np.ndarray) -> VehicleState:
        x, y, yaw, vx, vy, yaw_rate = (float(v) for v in self._state)
        surface, grip = self.surface_map.grip_at(x, y)
        zero = (0.0,) * 4
        wheels = WheelState(zero, zero, zero, zero, zero, zero, (grip.mu,) * 4, (surface,) * 4)
        return VehicleState(t=self._ticks * self.rates.control_dt, x=x, y=y, z=0.0, roll=0.0, pitch=0.0, yaw=yaw,
                            vx=vx, vy=vy, vz=0.0, roll_rate=0.0, pitch_rate=0.0, yaw_rate=yaw_rate,
                            ax=float(acceleration[0]), ay=float(acceleration[1]), tau=tau, delta=delta,
                            steer_rad=delta * self.params.max_steer_rad, surface=surface, wheels=wheels)

