"""How fast the high-fidelity simulator runs the deployment task: control steps per second of wall time."""

from __future__ import annotations

import time

import numpy as np

from s2s.core.sim.interface import Simulator
from s2s.core.transfer.lap import Controller, LapLimits, StartPerturbation, draw_start, run_lap
from s2s.core.transfer.reference import PROJECTION, LapReference


def lap_throughput(sim: Simulator, controller: Controller, reference: LapReference, start: StartPerturbation,
                   limits: LapLimits, rng: np.random.Generator, steps: int) -> dict[str, float]:
    """Drive runs from seeded starts (a new one after each lap or loss of control) until at least ``steps``
    control steps have run; everything a deployment does per step is timed: physics substeps, projection
    onto the track, observation, the controller (a policy's forward pass), and the resets between runs.

    Returns ``{"sps", "steps", "seconds", "runs"}``; ``sps`` counts control steps (one car).
    """
    done, runs, began = 0, 0, time.perf_counter()
    while done < steps:
        result = run_lap(sim, controller, reference, draw_start(reference, start, rng), limits, PROJECTION)
        done += len(result.trace.get("t", ()))
        runs += 1
    seconds = time.perf_counter() - began
    return {"sps": done / seconds, "steps": done, "seconds": seconds, "runs": runs}
