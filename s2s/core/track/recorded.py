"""A track from a recorded lap: the path the car drove as the centre-line, its speed as the reference.

The lap's samples (position and speed) are fitted with the same P-spline as the GPS conversion
(:mod:`s2s.core.track.spline`), with knots every ``knot_spacing_m`` — dense enough that the curve keeps
to the driven line through corners (:func:`path_offsets` measures it) — and resampled every metre,
starting at the start line. ``v_ref_mps`` is the recorded speed on the fitted curve. Widths are given
(the telemetry has no edges).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2s.core.config import Config, option
from s2s.core.geometry import nearest_on_polyline
from s2s.core.telemetry.laps import Gate, Lap
from s2s.core.telemetry.table import Telemetry
from s2s.core.track.bounds import Bounds, is_loop, with_bounds
from s2s.core.track.spline import fit_curve
from s2s.core.track.track import Track, TrackError

LATERAL_SMOOTH_M = 10.0  # curvature averaged over this much arc length for the peak lateral acceleration


@dataclass(frozen=True)
class LapConversion(Config):
    """How a recorded lap becomes a track file."""

    knot_spacing_m: float = option(3.0, "Spline knot spacing (m): the finest detail the centre-line keeps.", gt=0)
    smoothing: float = option(1.0, "Spline smoothing (dimensionless, ≥ 0): trades closeness for smoothness.", ge=0)
    w_left_m: float = option(4.5, "Distance from the centre-line to the left edge (m).", gt=0)
    w_right_m: float = option(4.5, "Distance from the centre-line to the right edge (m).", gt=0)


def lap_track(drive: Telemetry, lap: Lap, gate: Gate, cfg: LapConversion, name: str,
              bounds: Bounds | None = None) -> Track:
    """Lap ``lap`` of ``drive`` as a closed track starting at ``gate``; widths from ``bounds`` if given, else
    ``cfg``'s."""
    rows = slice(lap.first, lap.last + 1)
    samples = np.column_stack([drive.xy[rows], drive.speed[rows]])
    moving = np.concatenate([[True], np.linalg.norm(np.diff(samples[:, :2], axis=0), axis=1) > 1e-3])
    samples = samples[moving]
    if len(samples) < 8:
        raise TrackError(f"telemetry {drive.source}: lap {lap.index} has {len(samples)} distinct positions; "
                         "too few for a track")
    fitted = fit_curve(samples, closed=True, knot_spacing=cfg.knot_spacing_m, smoothing=cfg.smoothing)
    fitted = np.roll(fitted, -int(np.argmin(np.linalg.norm(fitted[:, :2] - gate.point, axis=1))), axis=0)
    width = np.ones(len(fitted))
    notes = (f"Recorded lap {lap.index} of {drive.source}: {lap.time_s:.2f} s, {lap.length_m:.1f} m driven.",
             f"Spline knots every {cfg.knot_spacing_m:g} m, smoothing {cfg.smoothing:g}.")
    track = Track(name, fitted[:, :2], width * cfg.w_left_m, width * cfg.w_right_m, closed=True,
                  v_ref=np.maximum(fitted[:, 2], 0.1), source=f"recorded lap: {drive.source}",
                  notes=notes if bounds else (*notes, f"Widths given: {cfg.w_left_m:g} m left, {cfg.w_right_m:g} m "
                                                      "right."))
    return with_bounds(track, bounds) if bounds else track


def polyline_track(points: np.ndarray, source: str, cfg: LapConversion, name: str, closed: bool | None = None,
                   bounds: Bounds | None = None) -> Track:
    """A centre-line polyline ``[N, 2]`` (m) as a track: fitted, resampled every metre, closed if its ends
    meet (or as ``closed`` says); no reference speed (``s2s deploy`` computes one)."""
    loop = is_loop(points) if closed is None else closed
    if loop and np.linalg.norm(points[-1] - points[0]) < 1e-6:
        points = points[:-1]  # a closing point that repeats the first
    fitted = fit_curve(points, closed=loop, knot_spacing=cfg.knot_spacing_m, smoothing=cfg.smoothing)
    width = np.ones(len(fitted))
    notes = (f"Centre-line from {source}: {len(points)} points, spline knots every {cfg.knot_spacing_m:g} m.",)
    track = Track(name, fitted, width * cfg.w_left_m, width * cfg.w_right_m, closed=loop, source=f"polyline: {source}",
                  notes=notes if bounds else (*notes, f"Widths given: {cfg.w_left_m:g} m left, {cfg.w_right_m:g} m "
                                                      "right."))
    return with_bounds(track, bounds) if bounds else track


def peak_lateral_mps2(track: Track) -> float:
    """Largest ``v_ref² · |κ|`` over the lap (m/s²), curvature averaged over ``LATERAL_SMOOTH_M``."""
    assert track.v_ref is not None
    step = track.length / len(track.xy)
    window = max(1, int(round(LATERAL_SMOOTH_M / step)))
    curvature = track.curvature()
    kappa = np.convolve(np.concatenate([curvature[-window:], curvature, curvature[:window]]),
                        np.ones(window) / window, mode="same")[window:-window]
    return float(np.max(track.v_ref**2 * np.abs(kappa)))


def path_offsets(track: Track, drive: Telemetry, lap: Lap) -> np.ndarray:
    """``[M]`` distance (m) from each of the lap's samples to the fitted centre-line: how far the fit strays
    from the line the car drove (corner cutting shows as large offsets at the apexes)."""
    return nearest_on_polyline(drive.xy[lap.first:lap.last + 1], track.xy, closed=True)[1]


def lap_rows(drive: Telemetry, laps: list[Lap], gate: Gate, cfg: LapConversion) -> list[dict]:
    """One summary per lap: time (s), length driven (m), top and mean speed (m/s), peak lateral
    acceleration on its fitted line (m/s²; None for a lap too sparse to fit)."""
    return [{"lap": lap.index, "time_s": round(lap.time_s, 3), "length_m": round(lap.length_m, 1),
             "top_speed_mps": round(lap.top_speed_mps, 2), "mean_speed_mps": round(lap.mean_speed_mps, 2),
             "peak_lateral_mps2": _peak_lateral(drive, lap, gate, cfg)} for lap in laps]


def _peak_lateral(drive: Telemetry, lap: Lap, gate: Gate, cfg: LapConversion) -> float | None:
    try:
        return round(peak_lateral_mps2(lap_track(drive, lap, gate, cfg, "lap")), 2)
    except TrackError:
        return None
