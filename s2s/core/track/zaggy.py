"""Convert a zaggy.ai ``track_data`` GPS polyline (MIT) into an s2s track, and the Putnam Park layout.

The source JSON is ``{name, short_name, start_finish, pts}`` with ``lat``/``lon`` in 1e-7 degrees (WGS84)
and ``elev`` in millimetres; the last point repeats the first. Conversion:

1. lat/lon → metres in a local east-north tangent plane at the start/finish point (WGS84 meridional and
   prime-vertical radii there; the track spans < 1 km, so the flat-plane error is below a millimetre per
   metre);
2. drop the point ranges a layout says are not part of the course;
3. fit a periodic smoothing spline (:mod:`s2s.core.track.spline`) and resample it every metre;
4. widths: the polyline has none, so a constant half-width is assumed on each side.

Putnam Park (``PUTNAM``): the published course is 10 turns, clockwise. The MIT polyline has two places
where it is not that course (docs/tracks.md, "Putnam Park"):

* points 11–31 make a 47 m-deep right–left–right excursion off the main straight, 236–312 m after the
  start/finish line, that no lap of the course drives (an optional loop or a recording error): **dropped**,
  so the straight is straight;
* points 161–172 replace the chicane at s ≈ 2250–2350 m with one sharp left kink up to 34 m off the
  course: **dropped**, giving the chicane-free 10-turn course (the chicane is not among the published
  10 turns).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from s2s.core.track.spline import fit_curve
from s2s.core.track.track import Track, TrackError

WGS84_A = 6_378_137.0
WGS84_E2 = 6.694379990141e-3


@dataclass(frozen=True)
class PolylineConversion:
    """How to turn one source polyline into a course."""

    name: str
    drop: tuple[tuple[int, int], ...] = ()  # inclusive index ranges of source points to leave out
    half_width_m: float = 4.5
    knot_spacing_m: float = 6.0
    smoothing: float = 1.0
    notes: tuple[str, ...] = ()


PUTNAM = PolylineConversion(
    name="putnam",
    drop=((4, 36), (159, 174)),
    half_width_m=4.5,  # the only machine-readable edges of Putnam are 8.6–9.5 m apart (mean 9.0)
    notes=("Converted from zaggyai/track_data (MIT, Copyright (c) 2024 zaggy.ai): 211 GPS points.",
           "Dropped source points 11-31: an excursion off the main straight that no lap drives.",
           "Dropped source points 161-172: a kink in place of the chicane; this is the 10-turn course.",
           "Widths are assumed: 4.5 m each side (no edges in the source)."),
)


def local_metres(lat_deg: np.ndarray, lon_deg: np.ndarray, lat0_deg: float, lon0_deg: float) -> np.ndarray:
    """``[N, 2]`` east, north (m) of WGS84 points relative to ``(lat0, lon0)``, on its tangent plane."""
    phi = math.radians(lat0_deg)
    w = math.sqrt(1 - WGS84_E2 * math.sin(phi) ** 2)
    meridional = WGS84_A * (1 - WGS84_E2) / w**3
    prime_vertical = WGS84_A / w
    east = np.radians(np.asarray(lon_deg) - lon0_deg) * prime_vertical * math.cos(phi)
    north = np.radians(np.asarray(lat_deg) - lat0_deg) * meridional
    return np.stack([east, north], 1)


def read_zaggy(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """Source points ``[N, 2]`` (m, local east-north at start/finish; the repeated closing point removed),
    elevation ``[N]`` (m, NaN where the source has 0) and the track's name."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        pts, sf = doc["pts"], doc.get("start_finish") or doc["pts"][0]
        lat = np.array([p["lat"] for p in pts], dtype=np.float64) * 1e-7
        lon = np.array([p["lon"] for p in pts], dtype=np.float64) * 1e-7
        elev = np.array([p.get("elev", 0) for p in pts], dtype=np.float64) * 1e-3
        lat0, lon0 = float(sf["lat"]) * 1e-7, float(sf["lon"]) * 1e-7
    except (OSError, ValueError, KeyError, TypeError, RecursionError) as err:
        raise TrackError(f"zaggy track file {path}: cannot be read ({type(err).__name__}: {err})") from None
    xy = local_metres(lat, lon, lat0, lon0)
    if len(xy) > 1 and np.linalg.norm(xy[-1] - xy[0]) < 0.5:
        xy, elev = xy[:-1], elev[:-1]
    return xy, np.where(elev == 0, np.nan, elev), str(doc.get("short_name") or doc.get("name") or Path(path).stem)


def convert(path: Path, layout: PolylineConversion) -> Track:
    """The course ``layout`` describes, from a zaggy source file, at 1 m spacing, closed."""
    xy, elev, source_name = read_zaggy(path)
    keep = np.ones(len(xy), dtype=bool)
    for first, last in layout.drop:
        if not 0 <= first <= last < len(xy):
            raise TrackError(f"layout {layout.name}: drop range {first}-{last} outside the {len(xy)} source points")
        keep[first:last + 1] = False
    xy, elev = xy[keep], elev[keep]
    known = np.isfinite(elev)
    # Elevation in whole metres is too coarse for slopes: fill the gaps, then smooth it with the curve.
    elev = np.interp(np.arange(len(elev)), np.flatnonzero(known), elev[known]) if known.any() else np.zeros(len(xy))
    fitted = fit_curve(np.column_stack([xy, elev]), closed=True, knot_spacing=layout.knot_spacing_m,
                       smoothing=layout.smoothing)
    width = np.full(len(fitted), layout.half_width_m)
    return Track(layout.name, fitted[:, :2], width, width, closed=True, z=fitted[:, 2],
                 source=f"zaggyai/track_data: {source_name}", notes=layout.notes)
