"""Road geometry for generated scenes: dense paths built from straights and arcs, corridors around them,
and the road edges of their union (scene frame, metres, radians)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

STEP_M = 0.5  # path sampling; fine enough that chords and arcs differ by < 1 mm on a 6 m radius
EDGE_TOLERANCE_M = 0.05  # road edges are simplified until they deviate this much from the union boundary


@dataclass(frozen=True, eq=False)
class Path:
    """A dense planar path: points ``[P, 2]``, headings ``[P]`` (rad, unwrapped), arc length ``[P]`` (m)."""

    xy: np.ndarray
    heading: np.ndarray
    s: np.ndarray

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def curvature(self) -> np.ndarray:
        """``[P]`` signed curvature (1/m, > 0 turning left) from the heading change per metre."""
        return np.gradient(self.heading, self.s)

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points ``[..., 2]`` and headings at arc lengths ``s`` (clamped to the path)."""
        s = np.clip(s, 0.0, self.length)
        xy = np.stack([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])], -1)
        return xy, np.interp(s, self.s, self.heading)

    def offset(self, lateral: np.ndarray | float) -> Path:
        """The path shifted ``lateral`` metres to the left (a scalar or one value per point): lanes and
        lane changes. Headings and arc length are recomputed from the shifted points."""
        normal = np.stack([-np.sin(self.heading), np.cos(self.heading)], -1)
        return from_points(self.xy + np.asarray(lateral)[..., None] * normal)

    def reversed(self) -> Path:
        return from_points(self.xy[::-1])


def from_points(xy: np.ndarray) -> Path:
    steps = np.diff(xy, axis=0)
    heading = np.unwrap(np.arctan2(steps[:, 1], steps[:, 0]))
    heading = np.concatenate([heading, heading[-1:]])
    return Path(xy, heading, np.concatenate([[0.0], np.cumsum(np.linalg.norm(steps, axis=1))]))


def build_path(x: float, y: float, heading: float, pieces: list[tuple[float, float]]) -> Path:
    """Chain pieces ``(length m, curvature 1/m)`` — straights have curvature 0 — from a start pose.

    Each piece is integrated exactly (constant curvature is a circular arc), so the path is G1-continuous.
    """
    xs, ys, hs = [x], [y], [heading]
    for length, kappa in pieces:
        n = max(1, int(np.ceil(length / STEP_M)))
        ds = length / n
        for _ in range(n):
            h0 = hs[-1]
            h1 = h0 + kappa * ds
            if abs(kappa) > 1e-9:  # exact arc chord
                xs.append(xs[-1] + (np.sin(h1) - np.sin(h0)) / kappa)
                ys.append(ys[-1] - (np.cos(h1) - np.cos(h0)) / kappa)
            else:
                xs.append(xs[-1] + ds * np.cos(h0))
                ys.append(ys[-1] + ds * np.sin(h0))
            hs.append(h1)
    xy = np.stack([xs, ys], -1)
    return Path(xy, np.asarray(hs), np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]))


def join(first: Path, second: Path) -> Path:
    """``second`` appended to ``first`` (its start should coincide with ``first``'s end)."""
    return from_points(np.concatenate([first.xy, second.xy[1:]]))


@dataclass(frozen=True, eq=False)
class Corridor:
    """Drivable band of ``half_width`` metres to each side of a centre path."""

    path: Path
    half_width: float

    @cached_property
    def _centre(self) -> np.ndarray:
        # Straights collapse to their two ends: the containment test then costs little per point.
        return simplify(self.path.xy, 0.05)

    def contains(self, points: np.ndarray, margin: float = 1e-3) -> np.ndarray:
        """``[P]`` bool: points strictly inside the band (not beyond its two ends)."""
        inside = np.zeros(len(points), dtype=bool)
        lo = self._centre.min(0) - self.half_width
        hi = self._centre.max(0) + self.half_width
        near = np.flatnonzero(((points >= lo) & (points <= hi)).all(1))
        if len(near) == 0:
            return inside
        p = points[near]
        a, b = self._centre[:-1], self._centre[1:]
        ab = b - a
        rel = p[:, None, :] - a[None]
        t = np.clip((rel * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
        dist = np.linalg.norm(rel - t[..., None] * ab[None], axis=-1)
        nearest = dist.argmin(1)
        rows = np.arange(len(p))
        beyond_start = (nearest == 0) & (t[rows, nearest] <= 0.0)
        beyond_end = (nearest == len(ab) - 1) & (t[rows, nearest] >= 1.0)
        inside[near] = (dist[rows, nearest] < self.half_width - margin) & ~beyond_start & ~beyond_end
        return inside


def union_edges(roads: list[Corridor], lanes: list[Corridor] = (), spacing: float = 2.0) -> np.ndarray:
    """Road-edge segments ``[S, 4]`` (x0, y0, x1, y1) bounding the union of the corridors.

    Each corridor's two side lines are sampled every ``spacing`` metres; samples inside another corridor
    are interior (an intersection, a merge) and dropped; the remaining runs are simplified polylines.
    ``lanes`` are vehicle routes' own corridors: where a route leaves the roads (a turn cutting a corner,
    a U-turn bay) they widen the drivable area; one lying wholly inside the roads changes nothing and is
    skipped, which keeps generation fast.
    """
    sides = {}
    for corridor in list(roads) + list(lanes):
        s = np.linspace(0.0, corridor.path.length, max(2, int(corridor.path.length / spacing) + 1))
        centre, heading = corridor.path.at(s)
        normal = np.stack([-np.sin(heading), np.cos(heading)], -1)
        sides[id(corridor)] = [centre + side * corridor.half_width * normal for side in (1.0, -1.0)]
    inside_roads = {id(c): [_inside_any(line, roads, c) for line in sides[id(c)]] for c in list(roads) + list(lanes)}
    active = list(roads) + [c for c in lanes if not all(m.all() for m in inside_roads[id(c)])]
    extra = active[len(roads):]
    segments = []
    for corridor in active:
        for line, in_road in zip(sides[id(corridor)], inside_roads[id(corridor)]):
            keep = ~in_road & ~_inside_any(line, extra, corridor)
            segments.extend(_runs_to_segments(line, keep))
    return np.asarray(segments, dtype=np.float64).reshape(-1, 4)


def _inside_any(points: np.ndarray, corridors: list[Corridor], skip: Corridor) -> np.ndarray:
    inside = np.zeros(len(points), dtype=bool)
    for other in corridors:
        if other is not skip:
            inside |= other.contains(points)
    return inside


def _runs_to_segments(line: np.ndarray, keep: np.ndarray) -> list[np.ndarray]:
    out = []
    start = None
    for k in range(len(line) + 1):
        inside_run = k < len(line) and keep[k]
        if inside_run and start is None:
            start = k
        elif not inside_run and start is not None:
            run = simplify(line[start:k])
            out.extend(np.concatenate([run[:-1], run[1:]], axis=1))
            start = None
    return out


def simplify(points: np.ndarray, tolerance: float = EDGE_TOLERANCE_M) -> np.ndarray:
    """Douglas–Peucker: the fewest points of a polyline ``[P, 2]`` within ``tolerance`` metres of it."""
    if len(points) < 3:
        return points
    keep = np.zeros(len(points), dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, len(points) - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        a, b = points[i], points[j]
        ab = b - a
        rel = points[i + 1:j] - a
        cross = np.abs(ab[0] * rel[:, 1] - ab[1] * rel[:, 0]) / max(np.linalg.norm(ab), 1e-12)
        k = int(cross.argmax())
        if cross[k] > tolerance:
            keep[i + 1 + k] = True
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
    return points[keep]
