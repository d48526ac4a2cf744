"""Where a deployment's cross-track error comes from: for bands of the track's curvature, how far the car ran
from the centre-line, how much of that was towards the inside of the turn, and how far below the reference
speed it drove (``diagnostics.json``, ``tracking_by_curvature``).

A policy that cuts corners shows an inside offset close to its |d| in the curved bands; one that wanders
shows |d| with an inside offset near zero; an expert shows neither. On straights the sign of the curvature
is close to noise, so their inside offset says little.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from s2s.core.track.track import Track
from s2s.core.transfer.lap import LapResult

# |curvature| band edges (1/m): straights, sweepers (radius > 100 m), corners (> 33 m), hairpins
CURVATURE_BANDS = (0.0, 0.002, 0.01, 0.03, math.inf)
SMOOTH_M = 20.0  # curvature averaged over this much track, as the corners of the track are found (Track.turns)


@dataclass(frozen=True)
class Band:
    """Every control step of every run whose car was where the track's |curvature| is in [lo, hi) 1/m; the
    means are None where no step was (strict JSON: null)."""

    curvature_lo: float
    curvature_hi: float | None  # None: no upper edge
    steps: int
    cte_m: float | None  # mean |d|
    inside_m: float | None  # mean d towards the inside of the turn (d · sign κ; d > 0 left, κ > 0 turning left)
    speed_error_mps: float | None  # mean speed − reference speed


def tracking_by_curvature(results: list[LapResult], track: Track) -> list[Band]:
    """One :class:`Band` for each band of :data:`CURVATURE_BANDS`, in order, driven through or not."""
    column = lambda name: np.concatenate([np.asarray(r.trace.get(name, []), dtype=np.float64)  # noqa: E731
                                          for r in results]) if results else np.zeros(0)
    s, d = column("s_m"), column("d_m")
    speed_error = column("speed") - column("ref_speed")
    kappa = track.sample(track.smoothed_curvature(SMOOTH_M), s)  # [steps] 1/m at each step's arc length
    bands = []
    for lo, hi in zip(CURVATURE_BANDS[:-1], CURVATURE_BANDS[1:]):
        inside = (np.abs(kappa) >= lo) & (np.abs(kappa) < hi)
        mean = lambda values: float(values[inside].mean()) if inside.any() else None  # noqa: E731
        bands.append(Band(lo, None if math.isinf(hi) else hi, int(inside.sum()), mean(np.abs(d)),
                          mean(d * np.sign(kappa)), mean(speed_error)))
    return bands
