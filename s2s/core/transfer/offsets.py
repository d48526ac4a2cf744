"""Where a deployment's cross-track error comes from: for bands of the track's curvature, how far the car ran
from the centre-line, how much of that was towards the inside of the turn, and how far below the reference
speed it drove (``diagnostics.json``, ``tracking_by_curvature``).

A policy that cuts corners shows an inside offset close to its |d| in the curved bands; one that wanders
shows |d| with an inside offset near zero; an expert shows neither.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from s2s.core.track.track import Track
from s2s.core.transfer.lap import LapResult

# |curvature| band edges (1/m): straights, sweepers (radius > 100 m), corners (> 33 m), hairpins
CURVATURE_BANDS = (0.0, 0.002, 0.01, 0.03, math.inf)


@dataclass(frozen=True)
class Band:
    """Every control step of every run whose car was where the track's |curvature| is in [lo, hi) 1/m."""

    curvature_lo: float
    curvature_hi: float | None  # None: no upper edge
    steps: int
    cte_m: float  # mean |d|
    inside_m: float  # mean d towards the inside of the turn (d · sign κ; d > 0 left, κ > 0 turning left)
    speed_error_mps: float  # mean speed − reference speed


def tracking_by_curvature(results: list[LapResult], track: Track) -> list[Band]:
    """The bands of :data:`CURVATURE_BANDS` that any run drove through."""
    if not results:
        return []
    column = lambda name: np.concatenate([np.asarray(r.trace.get(name, []), dtype=np.float64) for r in results])  # noqa: E731
    s, d = column("s_m"), column("d_m")
    speed_error = column("speed") - column("ref_speed")
    kappa = track.sample(track.curvature(), s)  # [steps] 1/m at each step's arc length
    bands = []
    for lo, hi in zip(CURVATURE_BANDS[:-1], CURVATURE_BANDS[1:]):
        inside = (np.abs(kappa) >= lo) & (np.abs(kappa) < hi)
        if inside.any():
            bands.append(Band(lo, None if math.isinf(hi) else hi, int(inside.sum()), float(np.abs(d[inside]).mean()),
                              float((d[inside] * np.sign(kappa[inside])).mean()), float(speed_error[inside].mean())))
    return bands
