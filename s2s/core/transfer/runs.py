"""One deployment run as a self-contained job, so that a deployment's runs can be driven in worker processes.

Each run gets a fresh simulator (a reused PyBullet world carries contact state from one run to the next), so
a run's outcome depends on its start alone, and a deployment is the same on one worker or several.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from s2s.core.dynamics.models import load_model
from s2s.core.parallel import report
from s2s.core.sim import PyBulletCar, Rates, Simulator, SurfaceMap, VehicleParams, VehicleState
from s2s.core.transfer.learned_car import LearnedCar
from s2s.core.transfer.lap import Controller, LapLimits, LapResult, Start, run_lap
from s2s.core.transfer.reference import LapReference


@dataclass(frozen=True)
class CarSpec:
    """The car a run drives on ``surface``: the high-fidelity PyBullet car, or where ``model`` names a dynamics
    artifact's folder, that model stepping the car (:class:`LearnedCar`, ``s2s deploy --sim learned``)."""

    vehicle: VehicleParams
    surface: SurfaceMap
    rates: Rates
    model: Path | None = None

    def make(self) -> Simulator:
        if self.model is None:
            return PyBulletCar(self.vehicle, self.surface, self.rates)
        return LearnedCar(load_model(self.model), self.vehicle, self.surface, self.rates)


@dataclass(frozen=True)
class RunJob:
    """Everything one run needs: who drives, the car and its surface, the lap, where it starts."""

    controller: Controller
    car: CarSpec
    reference: LapReference
    waypoints: str  # where they start: transfer.reference.WAYPOINT_CLOCKS
    limits: LapLimits
    start: Start
    threads: int  # torch threads for the controller
    keep_steps: bool  # return every control step's physics states (for the log)


@dataclass
class DrivenRun:
    """A run's result and, when kept, each control step's physics-rate states and trace row, in order."""

    result: LapResult
    steps: list[tuple[list[VehicleState], dict]]


def drive(job: RunJob) -> DrivenRun:
    """Drive ``job``'s run on a simulator of its own; counts one run towards the caller's progress."""
    torch.set_num_threads(job.threads)
    sim = job.car.make()
    steps: list[tuple[list[VehicleState], dict]] = []
    try:
        result = run_lap(sim, job.controller, job.reference, job.start, job.limits, job.waypoints,
                         (lambda states, row: steps.append((states, row))) if job.keep_steps else None)
    finally:
        sim.close()
    report(1)
    return DrivenRun(result, steps)
