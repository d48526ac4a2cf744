"""One driving session: the maneuver loop with supervision, yielding every control step."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from s2s.core.config import Config, option
from s2s.core.driving.controller import ControllerConfig, TrackingDriver
from s2s.core.driving.maneuvers import Maneuver, ManeuverConfig, sample_maneuver
from s2s.core.driving.supervisor import Supervisor, SupervisorConfig
from s2s.core.sim import Simulator, VehicleState


@dataclass(frozen=True)
class DriverConfig(Config):
    """The data-collection driver: maneuvers, controller and supervisor."""

    maneuvers: ManeuverConfig = option(default_factory=ManeuverConfig, doc="Maneuver library.")
    controller: ControllerConfig = option(default_factory=ControllerConfig, doc="Tracking controller.")
    supervisor: SupervisorConfig = option(default_factory=SupervisorConfig, doc="Arena and episodes.")


@dataclass(frozen=True)
class ControlStep:
    """One control period: the state at its start, the command held over it, and what followed."""

    episode: int  # local to the session, from 0
    step: int  # within the episode, from 0
    state: VehicleState  # at the start of the period
    tau: float
    delta: float
    maneuver: str
    substeps: list[VehicleState]  # physics-rate states during the period
    end: str | None  # why the episode ended after this step ("exit", "spin", "time"), else None


def drive(sim: Simulator, steps: int, cfg: DriverConfig, rng: np.random.Generator) -> Iterator[ControlStep]:
    """Drive ``steps`` control periods, starting new episodes whenever the supervisor ends one."""
    driver = TrackingDriver(cfg.controller, sim.params.wheelbase_m, sim.params.max_steer_rad,
                            sim.rates.control_dt, rng)
    supervisor = Supervisor(cfg.supervisor, rng)
    episode, step, maneuver, started = -1, 0, None, 0.0
    state: VehicleState | None = None
    for _ in range(steps):
        if state is None:  # a new episode
            episode, step, maneuver = episode + 1, 0, None
            state = sim.reset(*supervisor.start_pose())
            driver.reset()
        grip = sim.surface_map.coefficients(state.surface).mu
        ref, name = supervisor.override(state, grip), "return"
        if ref is None:
            ref = maneuver.reference(state.t - started, state.vx) if maneuver else None
            if ref is None:
                maneuver, started = _next_maneuver(rng, cfg.maneuvers, state, grip), state.t
                ref = maneuver.reference(0.0, state.vx)
            name = maneuver.kind
        tau, delta = driver.act(ref, state.vx, state.yaw_rate)
        after = sim.step(tau, delta)
        end = supervisor.end_reason(after)
        yield ControlStep(episode, step, state, tau, delta, name, list(sim.substeps), end)
        step += 1
        state = None if end else after


def _next_maneuver(rng: np.random.Generator, cfg: ManeuverConfig, state: VehicleState, grip: float) -> Maneuver:
    """A maneuver with something to do now (braking while already slow has not); else a short cruise."""
    for _ in range(10):
        maneuver = sample_maneuver(rng, cfg, state.vx, grip)
        if maneuver.reference(0.0, state.vx) is not None:
            return maneuver
    return Maneuver("cruise", 5.0, max(state.vx, cfg.min_speed_mps))
