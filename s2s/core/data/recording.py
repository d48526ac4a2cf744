"""Record driving: one task drives the simulator for a number of control steps on one surface layout and
returns its 10 Hz rows, writing the physics-rate MCAP log as it goes. Tasks are independent and seeded, so
they run in any order, in any process, with the same result. A task is driven by the scripted driver
(:mod:`s2s.core.driving.session`) or by a policy bundle (:mod:`s2s.core.driving.policy_driver`)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from s2s.core.data.dataset import RowBuffer
from s2s.core.data.mcap_log import RawLogWriter
from s2s.core.driving.arena import LAYOUTS, MixedLayoutConfig, surface_layout
from s2s.core.driving.policy_driver import PolicyDriverConfig, drive_policy, excitation
from s2s.core.driving.session import ControlStep, DriverConfig, drive
from s2s.core.parallel import report
from s2s.core.policy.bundle import load_policy
from s2s.core.signals import held_interrupts, ignoring_interrupts
from s2s.core.sim import Rates, Simulator, SurfaceMap, SurfaceTypes, VehicleParams
from s2s.core.transfer.lap import PolicyController

PROGRESS_EVERY = 50  # control steps between progress reports
SCRIPTED, POLICY = "script", "policy"  # who drives a task


@dataclass(frozen=True)
class PolicySource:
    """The policy bundle that drives policy tasks: its folder (loaded in the worker) and its ref."""

    folder: str
    ref: str
    driver: PolicyDriverConfig


@dataclass(frozen=True)
class RecordingSpec:
    """Everything a task needs besides its own slice (picklable, for worker processes)."""

    seed: int
    vehicle: VehicleParams
    rates: Rates
    surface_types: SurfaceTypes
    mixed: MixedLayoutConfig
    driver: DriverConfig
    viz_hz: int
    policy: PolicySource | None = None


@dataclass(frozen=True)
class RecordingTask:
    layout: str
    chunk: int  # index of this slice among the layout's slices
    steps: int  # control steps to drive
    log_path: str | None  # MCAP file to write, or None
    driver: str = SCRIPTED  # SCRIPTED or POLICY


def layout_surface(spec: RecordingSpec, layout: str) -> SurfaceMap:
    """The layout's surface map: seeded by (seed, layout) only, so every slice drives the same arena."""
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, LAYOUTS.index(layout)]))
    return surface_layout(layout, spec.driver.supervisor.arena_m, rng, spec.mixed, spec.surface_types)


def record(task: RecordingTask, spec: RecordingSpec) -> pa.Table:
    """Drive one task; episode ids in the returned table are local (0, 1, …).

    A control step is recorded whole, in the rows and the log, or not at all: SIGINT / SIGTERM (Ray's cancel
    arrives as SIGINT) are held back while it is written and then handled as the process handles them —
    an interrupt finishes the log so far; any other failure leaves the ``.partial`` file for
    ``s2s logs recover``."""
    from s2s.core.sim import PyBulletCar

    surface = layout_surface(spec, task.layout)
    rng = np.random.default_rng(np.random.SeedSequence(_stream(task, spec)))
    rows, threads = RowBuffer(), torch.get_num_threads()
    car, log = PyBulletCar(spec.vehicle, surface, spec.rates), None
    try:
        with held_interrupts():  # an interrupt while the log opens finishes it (empty) below
            log = _StepLog(task, spec, surface) if task.log_path else None
        for cs in _control_steps(car, task, spec, rng):
            with held_interrupts():
                rows.append(**_row(cs, surface, task.layout))
                if log:
                    log.write(cs)
            if len(rows) % PROGRESS_EVERY == 0:
                report(PROGRESS_EVERY * spec.rates.control_dt)
        report((len(rows) % PROGRESS_EVERY) * spec.rates.control_dt)
        if log:
            with held_interrupts():  # a stop that arrives now is honoured once the log is finished
                log.finish()
                log = None
    except KeyboardInterrupt:  # the log so far becomes a finished file, then stop
        if log:
            with ignoring_interrupts():
                log.finish()
            log = None
        raise
    finally:
        if log:
            log.abandon()  # any other failure: the .partial file stays for `s2s logs recover`
        car.close()
        torch.set_num_threads(threads)
    return rows.to_table()


def _row(cs: ControlStep, surface: SurfaceMap, layout: str) -> dict:
    """One control step as a dataset row (:data:`s2s.core.data.dataset.COLUMNS`): the state at its start,
    the command, the mean acceleration over its substeps."""
    s = cs.state
    return dict(episode=cs.episode, step=cs.step, t=s.t, x=s.x, y=s.y, yaw=s.yaw, vx=s.vx, vy=s.vy,
                yaw_rate=s.yaw_rate, tau=cs.tau, delta=cs.delta, steer_rad=s.steer_rad,
                ax=float(np.mean([u.ax for u in cs.substeps])), ay=float(np.mean([u.ay for u in cs.substeps])),
                surface=s.surface, mu=surface.coefficients(s.surface).mu, layout=layout, maneuver=cs.maneuver)


class _StepLog:
    """A task's raw MCAP log, written one control step (its physics substeps) at a time."""

    def __init__(self, task: RecordingTask, spec: RecordingSpec, surface: SurfaceMap):
        self.writer = RawLogWriter(Path(task.log_path), _log_metadata(spec, task))
        self.layout, self.hz = task.layout, spec.rates.physics_hz
        self.viz_every = max(1, spec.rates.physics_hz // spec.viz_hz)
        self.tick = 0  # physics substeps written
        try:
            self.writer.write_surface(0, surface.to_json()["patches"])
        except BaseException:
            self.writer.abandon()
            raise

    def ns(self) -> int:
        return self.tick * 1_000_000_000 // self.hz  # exact for any rate

    def write(self, cs: ControlStep) -> None:
        if cs.step == 0:
            self.writer.write("/episode", self.ns(), {"episode": cs.episode, "event": "start",
                                                      "layout": self.layout, "reason": ""})
        for sub in cs.substeps:
            self.tick += 1
            self.writer.write_state(self.ns(), cs.episode, sub)
            if self.tick % self.viz_every == 0:
                self.writer.write_pose(self.ns(), sub)
        if cs.end:
            self.writer.write("/episode", self.ns(), {"episode": cs.episode, "event": "end",
                                                      "layout": self.layout, "reason": cs.end})
            self.writer.flush()

    def finish(self) -> None:
        self.writer.finish()

    def abandon(self) -> None:
        self.writer.abandon()


def _stream(task: RecordingTask, spec: RecordingSpec) -> list[int]:
    """The task's random stream. A collect with a policy draws all of its tasks — the scripted ones too —
    from streams of their own: were its scripted slices the same seed's slices of a plain collect, distilling
    the two datasets together would put the same episodes on both sides of the split."""
    base = [spec.seed, LAYOUTS.index(task.layout), task.chunk + 1]
    if spec.policy is None:
        return base
    return base + [1 if task.driver == POLICY else 2]


def _control_steps(car: Simulator, task: RecordingTask, spec: RecordingSpec,
                   rng: np.random.Generator) -> Iterator[ControlStep]:
    if task.driver == SCRIPTED:
        return drive(car, task.steps, spec.driver, rng)
    assert spec.policy is not None
    torch.set_num_threads(1)  # one car's forward pass: more threads only contend with the other workers (reset
    # by record() afterwards: with one worker the task runs in the caller's process)
    policy = load_policy(Path(spec.policy.folder), "cpu", spec.policy.ref)
    car_size = (spec.vehicle.body_length_m, spec.vehicle.body_width_m)
    controller = PolicyController(policy, car_size, excitation(spec.policy.driver, spec.rates.control_dt, rng))
    return drive_policy(car, task.steps, spec.policy.driver, controller, spec.driver.supervisor.arena_m, rng)


def _log_metadata(spec: RecordingSpec, task: RecordingTask) -> dict[str, str]:
    return {"layout": task.layout, "slice": str(task.chunk), "seed": str(spec.seed), "driver": task.driver,
            "policy": spec.policy.ref if spec.policy and task.driver == POLICY else "",
            "episodes": "task-local ids from 0; summary.json tasks[].first_episode maps them to the dataset's",
            "physics_hz": str(spec.rates.physics_hz), "control_hz": str(spec.rates.control_hz)}
