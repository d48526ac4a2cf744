"""The inputs an exported model is checked on, and the check: its actions against the bundle's own.

Recorded inputs come from a deployment of the policy on the PyBullet car: step t's inputs are the state the
trace holds after step t − 1, the command applied then, and the reference waypoints from where the car then
was on the lap (the deployment's track, with its reference speeds). Without a deployment, inputs are drawn
around a car on a random arc (:func:`sampled`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from s2s.core import conventions as cv
from s2s.core.artifacts import DEPLOYMENT
from s2s.core.errors import S2SError
from s2s.core.export.formats import ExportError
from s2s.core.policy.step import CAR_SIZE, LABEL, LAST, REFERENCE, STATE, PolicyStep, Runtime
from s2s.core.registry import Version
from s2s.core.track.io import load_track
from s2s.core.transfer.reference import LapReference

BATCH = 1024  # rows per runtime call in the check
COMMAND = list(cv.ACTION.names)  # the trace's command columns (tau, delta)
TRACE_COLUMNS = ["run", "step", "s_m", *cv.STATE.names, *COMMAND, "surface"]  # of transfer.lap.TRACE_UNITS


@dataclass(frozen=True)
class Inputs:
    """``feeds {input name: [N, …]}``; the first ``recorded`` taken from ``recorded_in`` (a deployment's or a
    dataset's ref), with ``commands [recorded, 2]`` a deployment applied on them; the rest sampled."""

    feeds: dict[str, np.ndarray]
    recorded_in: str | None = None
    recorded: int = 0
    commands: np.ndarray | None = None

    def __len__(self) -> int:
        return len(next(iter(self.feeds.values())))

    @property
    def sampled(self) -> int:
        return len(self) - self.recorded

    def topped_up(self, extra: Inputs) -> Inputs:
        feeds = {name: np.concatenate([self.feeds[name], extra.feeds[name]]) for name in self.feeds}
        return Inputs(feeds, self.recorded_in, self.recorded, self.commands)


def recorded(deployment: Version, step: PolicyStep, dt: float, limit: int) -> Inputs:
    """Up to ``limit`` inputs rebuilt from ``deployment``'s trace (``dt``: the policy's control period, s).
    Someone else's deployment is read as data: missing columns, broken step order or non-finite values are
    refused with one line."""
    trace, track, size = _deployment_files(deployment)
    run, number = trace["run"], trace["step"]
    follows = np.flatnonzero((run[1:] == run[:-1]) & (number[1:] == number[:-1] + 1))[:limit] + 1  # rows t ≥ 1
    if not len(follows):
        raise ExportError(f"deployment {deployment.ref}: its trace holds no second step of any run")
    before = follows - 1
    k = step.observation.waypoints
    made = {STATE.name: np.stack([trace[name][before] for name in cv.STATE.names], -1),
            CAR_SIZE.name: np.tile(size, (len(before), 1)),
            LAST.name: np.stack([trace[c][before] for c in COMMAND], -1), LABEL.name: trace["surface"][before],
            REFERENCE.name: np.stack([track.waypoints(s, k, dt) for s in trace["s_m"][before]])}
    if not all(np.isfinite(made[name]).all() for name in step.inputs):
        raise ExportError(f"deployment {deployment.ref}: its trace or track holds non-finite values")
    commands = np.stack([trace[c][follows] for c in COMMAND], -1)
    return Inputs({name: made[name].astype(np.float32) for name in step.inputs}, deployment.ref, len(follows), commands)


def _deployment_files(deployment: Version) -> tuple[dict[str, np.ndarray], LapReference, list[float]]:
    """The trace's columns (float64 arrays), the lap reference of its track and the car's body size (m)."""
    try:
        table = pq.read_table(deployment.path(DEPLOYMENT.trace), columns=TRACE_COLUMNS)
        trace = {name: table.column(name).to_numpy(zero_copy_only=False).astype(np.float64) for name in TRACE_COLUMNS}
        track = load_track(deployment.path(DEPLOYMENT.track))
        vehicle = json.loads(deployment.path(DEPLOYMENT.summary).read_text())["vehicle"]  # size checked finite
        size = [float(vehicle["body_length_m"]), float(vehicle["body_width_m"])]
    except (OSError, KeyError, TypeError, ValueError, pa.ArrowException, S2SError) as err:  # damaged or foreign
        raise ExportError(f"deployment {deployment.ref}: cannot rebuild its observations ({str(err)[:160]})") from None
    if track.v_ref is None or not np.all(np.isfinite(track.v_ref)) or np.any(track.v_ref <= 0):
        raise ExportError(f"deployment {deployment.ref}: its track.json has no positive reference speeds")
    return trace, LapReference(track, track.v_ref), size


def sampled(step: PolicyStep, dt: float, count: int, seed: int) -> Inputs:
    """``count`` inputs of a car at 0–35 m/s, anywhere, heading anywhere, with a reference on an arc ahead
    of it (curvature up to 1/50 m, speeds near the car's), its previous command and surface at random."""
    rng = np.random.default_rng(seed)
    n, k = count, step.observation.waypoints
    yaw = rng.uniform(-np.pi, np.pi, n)
    speed = rng.uniform(0.0, 35.0, n)
    state = np.column_stack([rng.uniform(-500, 500, (n, 2)), yaw, speed, rng.normal(0, 0.5, n), rng.normal(0, 0.2, n)])
    curvature = rng.uniform(0.001, 0.02, (n, 1)) * rng.choice([-1.0, 1.0], (n, 1))  # 1/m, never 0
    ref_speed = np.clip(speed + rng.normal(0, 3.0, n), 0.0, None)
    arc = ref_speed[:, None] * dt * np.arange(1, k + 1)  # [n, K] m along the arc
    heading = yaw[:, None] + curvature * arc
    along, side = np.sin(curvature * arc) / curvature, (1 - np.cos(curvature * arc)) / curvature  # ego frame (m)
    x = state[:, [cv.X]] + along * np.cos(yaw)[:, None] - side * np.sin(yaw)[:, None]
    y = state[:, [cv.Y]] + along * np.sin(yaw)[:, None] + side * np.cos(yaw)[:, None]
    made = {STATE.name: state, CAR_SIZE.name: np.column_stack([rng.uniform(4.0, 5.2, n), rng.uniform(1.6, 2.0, n)]),
            LAST.name: rng.uniform(-1, 1, (n, 2)), LABEL.name: rng.integers(0, 2, n).astype(np.float64),
            REFERENCE.name: np.stack([x, y, cv.wrap_angle(heading), np.repeat(ref_speed[:, None], k, 1)], -1)}
    return Inputs({name: made[name].astype(np.float32) for name in step.inputs})


def scaled_error(exported: np.ndarray, original: np.ndarray) -> float:
    """The largest |exported − original| / max(1, |original|): the absolute difference for a policy's actions
    (in [-1, 1]), relative for a dynamics model's deltas (metres at speed), so one tolerance fits both."""
    return float((np.abs(exported - original) / np.maximum(1.0, np.abs(original))).max())


def outputs(run: Runtime, inputs: Inputs) -> np.ndarray:
    """``[N, …]``: ``run``'s output on every input, in batches of :data:`BATCH`."""
    return np.concatenate([run({name: value[i:i + BATCH] for name, value in inputs.feeds.items()})
                           for i in range(0, len(inputs), BATCH)])
