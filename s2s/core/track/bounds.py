"""Track widths from boundary polylines: each centre-line point's distance to the edge on either side.

A polyline file (a boundary, or a centre-line for ``s2s track import-xy``) is a CSV of ``x, y`` (m, the
track's frame; more columns, such as ``z``, are ignored), one point per row, with or without a header line;
``#`` lines are comments. A polyline whose ends meet (within 5 % of its length) is a loop. The two
boundaries may be given in either order: at each centre-line point one must lie to its left and the other
to its right.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from s2s.core.geometry import arc_length, nearest_on_polyline
from s2s.core.track.track import Track, TrackError

CLOSED_GAP = 0.05  # a boundary whose end is this share of its length from its start is a loop


def read_polyline(path: Path) -> np.ndarray:
    """``[N, 2]`` x, y (m) from a boundary file."""
    rows, header_seen = [], False
    try:
        lines = Path(path).read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise TrackError(f"boundary file {path}: cannot be read ({err})") from None
    for number, line in enumerate(lines, start=1):
        cells = [c.strip() for c in line.split(",")]
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            x, y = float(cells[0]), float(cells[1])
        except (ValueError, IndexError):
            if not rows and not header_seen:
                header_seen = True  # the header line, before the first point
                continue
            raise TrackError(f"boundary file {path}: line {number} is not x, y numbers") from None
        if not (np.isfinite(x) and np.isfinite(y)):
            raise TrackError(f"boundary file {path}: line {number} is not finite")
        rows.append((x, y))
    points = np.array(rows, dtype=np.float64).reshape(-1, 2)
    if len(points) < 2 or arc_length(points)[-1] < 1.0:
        raise TrackError(f"boundary file {path}: {len(points)} points spanning {arc_length(points)[-1]:.1f} m; a "
                         "boundary is a line along the track")
    return points


def is_loop(points: np.ndarray) -> bool:
    """Whether a polyline ``[N, 2]`` (m) ends where it starts (within ``CLOSED_GAP`` of its length)."""
    return bool(np.linalg.norm(points[-1] - points[0]) <= CLOSED_GAP * arc_length(points)[-1])


@dataclass(frozen=True)
class Bounds:
    """Two boundary polylines ``[N, 2]`` (m) and the files they came from (named in errors and notes)."""

    first: np.ndarray
    second: np.ndarray
    sources: tuple[str, str]

    @classmethod
    def read(cls, first: Path, second: Path) -> Bounds:
        return cls(read_polyline(first), read_polyline(second), (str(first), str(second)))


def with_bounds(track: Track, bounds: Bounds) -> Track:
    """``track`` with per-point widths to the two boundaries."""
    tangent = np.gradient(track.xy, axis=0)
    sources = bounds.sources
    sides, gaps = [], []
    for bound in (bounds.first, bounds.second):
        nearest, gap = nearest_on_polyline(track.xy, bound, closed=is_loop(bound))
        offset = nearest - track.xy
        sides.append(np.sign(tangent[:, 0] * offset[:, 1] - tangent[:, 1] * offset[:, 0]))
        gaps.append(gap)
    same = np.flatnonzero(sides[0] == sides[1])
    if len(same):
        k = int(same[0])
        raise TrackError(f"boundaries {sources[0]} and {sources[1]}: both lie on the same side of the centre-line "
                         f"at s = {track.s[k]:.0f} m (x {track.xy[k, 0]:.1f}, y {track.xy[k, 1]:.1f}); they must "
                         "enclose it, in the track's frame")
    left_is_first = sides[0] > 0
    w_left = np.where(left_is_first, gaps[0], gaps[1])
    w_right = np.where(left_is_first, gaps[1], gaps[0])
    try:
        return Track(track.name, track.xy, w_left, w_right, track.closed, track.z, track.v_ref, track.source,
                     (*track.notes, f"Widths from the boundaries {sources[0]} and {sources[1]}."))
    except TrackError as err:
        raise TrackError(f"boundaries {sources[0]} and {sources[1]}: {err}") from None
