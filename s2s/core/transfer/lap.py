"""One deployment run: a controller — a policy bundle, or a classical expert as the ceiling — drives the
high-fidelity car round a track until it completes the lap or loses control.

Every control period (the policy's dt, 10 Hz; the simulator integrates its physics steps, 200 Hz, in
between) the loop projects the car onto the centre-line, and a policy's observation is built with the
*same* functions and the policy's own normalisation as the learned env
(:mod:`s2s.core.tracking.observation`); the policy's deterministic action is applied. Errors compare the
state after the step, s_{t+1}, with the first waypoint given at t (paper §Metrics, one-step delay).

Loss of control (docs/deploy.md):
    off_road  the car's centre of gravity is beyond a track edge (more than half the car off the road)
    spin       the car points more than ``spin_heading_deg`` away from the track's direction, or its body
               slides sideways at more than ``spin_sideslip_deg`` (above 5 m/s)
    stalled    the car covered less than ``stall_m`` of the track in the last ``stall_s`` (it stopped)
    timeout    the lap is not done after ``time_factor`` × the reference lap time (crawling)
    fault      the simulator failed numerically (a learned model's prediction: ``s2s deploy --sim learned``)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch

from s2s.core import conventions as cv
from s2s.core.config import Config, option
from s2s.core.errors import ConfigError
from s2s.core.policy.bundle import Policy
from s2s.core.policy.step import Eager, PolicyStep, Runtime, step_inputs
from s2s.core.sim.interface import Simulator, VehicleState
from s2s.core.track.track import Track
from s2s.core.transfer.reference import SCHEDULE, WAYPOINT_CLOCKS, LapReference, Pace, ReferenceClock

OUTCOMES = ("lap", "off_road", "spin", "stalled", "timeout", "fault")
# The per-step trace: column → unit (docs/deploy.md). Pose and velocities are s_{t+1}, after the step;
# ``t`` is when the step began; ``ref_*`` is the first waypoint given at t, and ``lag_m`` how far the car was
# behind the reference's schedule then (ReferenceClock; 0 when the waypoints follow the car's projection).
TRACE_UNITS = {
    "t": "s", "s_m": "m", "d_m": "m", "x": "m", "y": "m", "yaw": "rad", "vx": "m/s", "vy": "m/s",
    "yaw_rate": "rad/s", "speed": "m/s", "tau": "1", "delta": "1", "surface": "id", "mu": "1",
    "ref_x": "m", "ref_y": "m", "ref_yaw": "rad", "ref_speed": "m/s", "cte_m": "m", "pte_m": "m",
    "he_rad": "rad", "ste_mps": "m/s", "steer_d1": "1", "latency_ms": "ms", "lag_m": "m",
}


@dataclass(frozen=True)
class LapLimits(Config):
    """When a run counts as having lost control."""

    spin_heading_deg: float = option(90.0, "Spin: heading off the track's direction by more than this.", gt=0,
                                     le=180)
    spin_sideslip_deg: float = option(45.0, "Spin: body sideslip |atan2(vy, vx)| above this, at > 5 m/s.", gt=0,
                                      le=90)
    stall_s: float = option(10.0, "Stalled: the car covered less than stall_m of the track in this many "
                                  "seconds (0 = never stalled) ...", ge=0, le=3600)
    stall_m: float = option(5.0, "... (m; a stopped car would otherwise sit out the whole timeout).", ge=0)
    time_factor: float = option(2.5, "Timeout after this many reference lap times.", gt=1)


@dataclass(frozen=True)
class StartPerturbation(Config):
    """Seeded start of each run: uniform draws in ± these ranges around the start line on the reference."""

    along_m: float = option(10.0, "Start up to this far past the line (m, uniform in [0, along_m]).", ge=0)
    lateral_m: float = option(0.5, "Lateral offset from the centre-line, ± (m).", ge=0)
    heading_rad: float = option(0.03, "Heading error, ± (rad).", ge=0)
    speed_fraction: float = option(0.1, "Start speed = reference × (1 − U(0, this)).", ge=0, lt=1)


@dataclass(frozen=True)
class Start:
    s: float
    d: float
    heading: float
    speed: float


def draw_start(reference: LapReference, cfg: StartPerturbation, rng: np.random.Generator) -> Start:
    s = float(rng.uniform(0.0, cfg.along_m)) if cfg.along_m else 0.0
    return Start(s, float(rng.uniform(-cfg.lateral_m, cfg.lateral_m)),
                 float(rng.uniform(-cfg.heading_rad, cfg.heading_rad)),
                 float(reference.speed(s) * (1.0 - rng.uniform(0.0, cfg.speed_fraction))))


@dataclass
class LapResult:
    """The run's outcome and its per-control-step trace (columns of equal length)."""

    outcome: str
    progress_m: float
    duration_s: float
    trace: dict[str, list] = field(default_factory=dict)


StepHook = Callable[[list[VehicleState], dict], None]


class Controller(Protocol):
    """What drives the car in a run: a policy bundle (:class:`PolicyController`) or a classical expert
    (:mod:`s2s.core.transfer.expert`)."""

    dt: float  # control period (s)
    waypoints: int  # how many reference points ``act`` is given
    pace: Pace  # how far its waypoints may run ahead of it on the reference's schedule (ReferenceClock)

    def reset(self) -> None:
        """Forget any state of the previous run."""

    def act(self, state: VehicleState, ref: np.ndarray, s: float) -> np.ndarray:
        """The command ``[2]`` (τ, δ) for the car ``state``, the reference waypoints ``ref [K, 4]``
        (conventions.REFERENCE, world frame) and the car's unwrapped arc length ``s`` (m)."""


class PolicyController:
    """A policy bundle's deterministic command: its whole control step (:class:`PolicyStep`: observation,
    network, envelope) run by ``runtime`` — torch on ``device`` by default, or an exported model (``s2s
    deploy --runtime``). ``excitation`` (optional) returns a ``[2]`` perturbation added to every command,
    which the policy then observes as its previous command (data collection)."""

    def __init__(self, policy: Policy, car_size: tuple[float, float],
                 excitation: Callable[[], np.ndarray] | None = None, runtime: Runtime | None = None,
                 device: str | torch.device = "cpu"):
        self.dt, self.waypoints = policy.dt, policy.observation.waypoints
        self.pace = Pace.of_policy(policy.info, "the policy bundle")  # what its training allowed
        self.step = PolicyStep(policy)
        self.runtime = runtime or Eager(self.step, device)
        self.size = np.asarray(car_size, dtype=np.float32)  # [2] body length, width (m)
        self.excitation = excitation
        self.reset()

    def reset(self) -> None:
        # A run starts on the reference at zero yaw rate: the learned env's start command for that is (0, 0).
        self.last_action = np.zeros(2, dtype=np.float32)  # [2] conventions.ACTION: the previous command

    def act(self, state: VehicleState, ref: np.ndarray, s: float) -> np.ndarray:
        action = self.runtime(step_inputs(self.step, state.state(), self.size, ref, self.last_action,
                                          state.surface))[0]
        if self.excitation is not None:  # added in float32, as the command is
            action = np.clip(action + np.asarray(self.excitation(), dtype=np.float32), -1.0, 1.0)
        self.last_action = action
        return action


@dataclass(frozen=True)
class LapStep:
    """One control step of a run: the state before and after it, the command held, the physics-rate states
    in between, the trace row, and why the run ends here (an outcome of :data:`OUTCOMES`), or None."""

    before: VehicleState
    after: VehicleState
    action: np.ndarray  # [2] conventions.ACTION
    substeps: list[VehicleState]
    row: dict
    end: str | None


def lap_steps(sim: Simulator, controller: Controller, reference: LapReference, start: Start,
              limits: LapLimits, waypoints: str) -> Iterator[LapStep]:
    """Drive one lap from ``start``, one :class:`LapStep` per control step; the last one has ``end`` set.
    ``waypoints`` (:data:`WAYPOINT_CLOCKS`): they follow the reference's schedule at the controller's pace,
    or the car's projection (:class:`ReferenceClock`)."""
    track = reference.track
    x, y = track.position(start.s) + start.d * _left(track.heading(start.s))
    state = sim.reset(float(x), float(y), float(track.heading(start.s) + start.heading), start.speed)
    controller.reset()
    s_unwrapped, prev_delta, s_history = start.s, None, []
    if waypoints not in WAYPOINT_CLOCKS:
        raise ConfigError(f"waypoints = {waypoints!r}: expected one of {', '.join(WAYPOINT_CLOCKS)}")
    clock = ReferenceClock(reference, start.s, controller.dt, controller.pace if waypoints == SCHEDULE else None)
    max_time = limits.time_factor * reference.lap_time
    stall_steps = math.ceil(limits.stall_s / controller.dt)
    while True:
        ref = reference.waypoints(clock.s, controller.waypoints, controller.dt)
        lag = clock.lag(s_unwrapped)
        began = time.perf_counter()
        action = controller.act(state, ref, s_unwrapped)
        latency_ms = 1e3 * (time.perf_counter() - began)
        before = state
        state = sim.step(float(action[0]), float(action[1]))
        s_new, d = track.project(np.array([state.x, state.y]), near_s=s_unwrapped)
        s_unwrapped = _advance(track, s_unwrapped, s_new)
        clock.advance(s_unwrapped)
        s_history.append(s_unwrapped)
        row = _row(before, state, action, ref[0], s_unwrapped, d, latency_ms,
                   math.nan if prev_delta is None else abs(float(action[1]) - prev_delta), lag)
        prev_delta = float(action[1])
        end = ("fault" if sim.faulted else None) \
            or _lost_control(state, track.heading(s_new), abs(d) > track.half_width(s_new, d), limits) \
            or _stalled(s_history, stall_steps, limits.stall_m) \
            or ("lap" if s_unwrapped - start.s >= lap_length(track, start) else None) \
            or ("timeout" if state.t >= max_time else None)
        yield LapStep(before, state, action, list(sim.substeps), row, end)
        if end:
            return


def run_lap(sim: Simulator, controller: Controller, reference: LapReference, start: Start, limits: LapLimits,
            waypoints: str, on_step: StepHook | None = None) -> LapResult:
    """Drive one lap from ``start`` (waypoints as in :func:`lap_steps`); ``on_step(physics_states, row)`` sees
    every control step (for logs)."""
    trace: dict[str, list] = {}
    for step in lap_steps(sim, controller, reference, start, limits, waypoints):
        for key, value in step.row.items():
            trace.setdefault(key, []).append(value)
        if on_step is not None:
            on_step(step.substeps, step.row)
    progress = float(np.clip(step.row["s_m"] - start.s, 0.0, lap_length(reference.track, start)))
    return LapResult(step.end or "timeout", progress, step.after.t, trace)


def lap_length(track: Track, start: Start) -> float:
    """What a run must drive (m): the lap of a closed track, or from the start to the end of an open one."""
    return track.length if track.closed else track.length - start.s


def _advance(track: Track, s_unwrapped: float, s_new: float) -> float:
    """Unwrapped arc length after moving to the projection ``s_new`` (m); a closed track's line crossing
    is a small step, not a jump of one lap."""
    step = s_new - float(track.wrap(s_unwrapped))
    if track.closed:
        step = (step + track.length / 2) % track.length - track.length / 2
    return s_unwrapped + step


def _row(before: VehicleState, after: VehicleState, action: np.ndarray, target: np.ndarray, s: float, d: float,
         latency_ms: float, steer_change: float, lag: float) -> dict:
    return {
        "t": before.t, "s_m": s, "d_m": d, "x": after.x, "y": after.y, "yaw": after.yaw, "vx": after.vx,
        "vy": after.vy, "yaw_rate": after.yaw_rate, "speed": after.speed, "tau": float(action[0]),
        "delta": float(action[1]), "surface": int(after.surface), "mu": float(np.mean(after.wheels.mu)),
        "ref_x": float(target[0]), "ref_y": float(target[1]), "ref_yaw": float(target[2]),
        "ref_speed": float(target[3]), "cte_m": abs(d),
        "pte_m": float(math.hypot(after.x - target[0], after.y - target[1])),
        "he_rad": abs(float(cv.wrap_angle(after.yaw - target[2]))), "ste_mps": abs(after.speed - float(target[3])),
        "steer_d1": steer_change, "latency_ms": latency_ms, "lag_m": lag,
    }


def _lost_control(state: VehicleState, track_heading: float, off_track: bool, limits: LapLimits) -> str | None:
    if off_track:
        return "off_road"
    heading_error = abs(float(cv.wrap_angle(state.yaw - track_heading)))
    sideslip = abs(math.atan2(state.vy, abs(state.vx))) if state.speed > 5.0 else 0.0
    if heading_error > math.radians(limits.spin_heading_deg) or sideslip > math.radians(limits.spin_sideslip_deg):
        return "spin"
    return None


def _stalled(s_m: list[float], steps: int, metres: float) -> str | None:
    """``stalled`` when the last ``steps`` control steps of arc length ``s_m`` (m) gained under ``metres``
    (never with ``steps`` 0)."""
    return "stalled" if 0 < steps < len(s_m) and s_m[-1] - s_m[-1 - steps] < metres else None


def _left(yaw: float) -> np.ndarray:
    return np.array([-math.sin(yaw), math.cos(yaw)])
