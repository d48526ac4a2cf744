"""Build the development track ``dev-circuit`` (s2s/data/tracks/dev-circuit.json), s2s's own circuit for
choosing changes to training and deployment without touching the evaluation track (docs/tracks.md).

A clockwise road course described as straights and constant-radius arcs (turtle geometry), closed exactly
by solving for the lengths of two straights, then smoothed by the same P-spline the Putnam conversion uses
(so curvature ramps into each corner) and resampled at 1 m. Its corners span Putnam's range — a fast sweeper,
a hairpin, left and right turns of 30–120 m radius, a 160° corner — but none of its geometry comes from
Putnam.

    python scripts/make_dev_track.py            # rewrites the shipped file
    python scripts/make_dev_track.py --out /tmp/dev-circuit.json
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from s2s.core.track.io import SHIPPED, save_track
from s2s.core.track.spline import fit_curve
from s2s.core.track.track import Track

# (kind, length or radius in m, heading change in degrees: < 0 turns right); "S?" straights are solved for.
SEGMENTS = (
    ("S?", 450.0, 0.0), ("A", 85.0, -80.0), ("S", 140.0, 0.0), ("A", 45.0, -75.0), ("S", 110.0, 0.0),
    ("A", 110.0, 55.0), ("S", 90.0, 0.0), ("A", 28.0, -125.0), ("S?", 160.0, 0.0), ("A", 60.0, 105.0),
    ("S", 120.0, 0.0), ("A", 42.0, -160.0), ("S", 170.0, 0.0), ("A", 95.0, -55.0), ("S", 90.0, 0.0),
    ("A", 120.0, -25.0),
)
HALF_WIDTH_M = 4.5  # Putnam's ≈ 9 m of road


def turtle(segments: tuple, step: float = 1.0) -> np.ndarray:
    """``[N, 2]`` points along the segments from (0, 0) heading east, every ``step`` m (last point = end)."""
    points, heading, at = [np.zeros(2)], 0.0, np.zeros(2)
    for kind, size, angle in segments:
        if kind.startswith("S"):
            for _ in range(max(1, int(size / step))):
                at = at + (size / max(1, int(size / step))) * np.array([math.cos(heading), math.sin(heading)])
                points.append(at)
        else:
            turn = math.radians(angle)
            count = max(2, int(abs(turn) * size / step))
            for k in range(count):
                heading += turn / count
                chord = 2 * size * math.sin(abs(turn) / count / 2)
                at = at + chord * np.array([math.cos(heading - turn / count / 2), math.sin(heading - turn / count / 2)])
                points.append(at)
    return np.array(points)


def closed_segments() -> tuple:
    """``SEGMENTS`` with the two ``S?`` straights lengthened so the path ends where it began."""
    free = [i for i, seg in enumerate(SEGMENTS) if seg[0] == "S?"]
    end = turtle(SEGMENTS)[-1]
    directions = []
    for i in free:  # the end moves linearly with each free straight's length, along that straight's heading
        longer = tuple((k, s + (1.0 if j == i else 0.0), a) for j, (k, s, a) in enumerate(SEGMENTS))
        directions.append(turtle(longer)[-1] - end)
    extra = np.linalg.solve(np.column_stack(directions), -end)
    return tuple((k, s + (extra[free.index(j)] if j in free else 0.0), a) for j, (k, s, a) in enumerate(SEGMENTS))


def build() -> Track:
    path = turtle(closed_segments())[:-1]
    keep = np.r_[True, np.linalg.norm(np.diff(path, axis=0), axis=1) > 0.5]
    xy = fit_curve(path[keep], closed=True, knot_spacing=8.0, smoothing=2.0)
    width = np.full(len(xy), HALF_WIDTH_M)
    return Track("dev-circuit", xy, width, width, closed=True, source="s2s: scripts/make_dev_track.py",
                 notes=("s2s's development track: straights and arcs, no geometry from any evaluation track",))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path(SHIPPED) / "dev-circuit.json",
                        help="where to write the track (default: the shipped file)")
    out = parser.parse_args().out
    track = build()
    save_track(track, out)
    print(f"wrote {out}: {track.length:.1f} m, {len(track.turns())} corners")


if __name__ == "__main__":
    main()
