"""A race track: a centre-line with widths, in a local metric frame (conventions: x east, y north, m).

Arc length ``s`` runs along the centre-line in driving order from the first point (the start/finish line of
a closed track). The lateral offset ``d`` is positive to the left of travel. Frenet lookups are what the
deployment loop asks every control step: where the car is along the lap, how far off the centre it is, and
where the track goes next.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from s2s.core import conventions as cv
from s2s.core.errors import S2SError
from s2s.core.geometry import arc_length

MIN_POINTS = 4
MIN_LENGTH_M = 50.0
MAX_COORDINATE_M = 1e6  # a local metric frame: 1000 km from its origin is already not one
MAX_WIDTH_M = 100.0
MAX_SPEED_MPS = 150.0  # 540 km/h: above any road car's top speed


class TrackError(S2SError):
    """A track file or track description that cannot be used."""


@dataclass(frozen=True)
class Turn:
    """A corner: where it starts, its apex (largest curvature) and ends (s, m), direction and angle."""

    start_m: float
    apex_m: float
    end_m: float
    direction: str  # "L" or "R"
    angle_rad: float  # signed heading change, > 0 left
    min_radius_m: float


@dataclass(frozen=True)
class Track:
    """``xy [N, 2]`` centre-line (m), ``w_left``/``w_right [N]`` distance to each edge (m, > 0), optional
    ``z [N]`` elevation (m) and ``v_ref [N]`` reference speed (m/s). A closed track does not repeat its
    first point at the end."""

    name: str
    xy: np.ndarray
    w_left: np.ndarray
    w_right: np.ndarray
    closed: bool = True
    z: np.ndarray | None = None
    v_ref: np.ndarray | None = None
    source: str = ""
    notes: tuple[str, ...] = ()
    s: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        xy = _column(self.xy, "centre-line x, y", self.name, width=2)
        if not (np.abs(xy) <= MAX_COORDINATE_M).all():
            raise TrackError(f"track {self.name!r}: centre-line coordinates beyond ±{MAX_COORDINATE_M:g} m; a track "
                             "is given in a local metric frame (metres from a point near it)")
        n = len(xy)
        if n < MIN_POINTS:
            raise TrackError(f"track {self.name!r}: {n} centre-line points; need at least {MIN_POINTS}")
        for label in ("w_left", "w_right", "z", "v_ref"):
            value = getattr(self, label)
            if value is None:
                continue
            value = _column(value, label, self.name, length=n)
            if label.startswith("w") and not ((value > 0) & (value <= MAX_WIDTH_M)).all():
                raise TrackError(f"track {self.name!r}: {label} must be in (0, {MAX_WIDTH_M:g}] m everywhere "
                                 f"(found {value.min():g} to {value.max():g})")
            if label == "v_ref" and not ((value > 0) & (value <= MAX_SPEED_MPS)).all():
                raise TrackError(f"track {self.name!r}: v_ref must be in (0, {MAX_SPEED_MPS:g}] m/s everywhere "
                                 f"(found {value.min():g} to {value.max():g})")
            if label == "z" and not (np.abs(value) <= MAX_COORDINATE_M).all():
                raise TrackError(f"track {self.name!r}: z beyond ±{MAX_COORDINATE_M:g} m")
            object.__setattr__(self, label, value)
        object.__setattr__(self, "xy", xy)
        loop = np.vstack([xy, xy[:1]]) if self.closed else xy
        if (np.linalg.norm(np.diff(loop, axis=0), axis=1) < 1e-6).any():
            raise TrackError(f"track {self.name!r}: two consecutive centre-line points coincide")
        object.__setattr__(self, "s", arc_length(loop))
        if self.length < MIN_LENGTH_M:
            raise TrackError(f"track {self.name!r}: {self.length:.1f} m long; need at least {MIN_LENGTH_M:g} m")
        crossing = _self_crossing(loop, self.closed)
        if crossing is not None:
            raise TrackError(f"track {self.name!r}: the centre-line crosses itself (at s = {self.s[crossing[0]]:.0f} "
                             f"m and {self.s[crossing[1]]:.0f} m); tracks with bridges are not supported")

    # --- geometry ------------------------------------------------------------------------------
    @property
    def length(self) -> float:
        """Centre-line length (m); for a closed track, the lap."""
        return float(self.s[-1])

    @property
    def clockwise(self) -> bool:
        x, y = self.xy[:, 0], self.xy[:, 1]
        return bool(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) < 0)

    def wrap(self, s: np.ndarray | float) -> np.ndarray:
        """Arc length folded into the lap for a closed track, clipped to [0, length] for an open one."""
        s = np.asarray(s, dtype=np.float64)
        return np.mod(s, self.length) if self.closed else np.clip(s, 0.0, self.length)

    def _loop(self, values: np.ndarray) -> np.ndarray:
        return np.concatenate([values, values[:1]]) if self.closed else values

    def sample(self, values: np.ndarray, s: np.ndarray | float) -> np.ndarray:
        """A per-point quantity ``[N]`` linearly interpolated at arc lengths ``s``."""
        return np.interp(self.wrap(s), self.s, self._loop(values))

    def position(self, s: np.ndarray | float) -> np.ndarray:
        """``[..., 2]`` centre-line point at ``s`` (m)."""
        return np.stack([self.sample(self.xy[:, 0], s), self.sample(self.xy[:, 1], s)], -1)

    def heading(self, s: np.ndarray | float) -> np.ndarray:
        """Direction of travel at ``s`` (rad, world frame), from the centre-line segment containing ``s``."""
        tangent = np.diff(self._loop(self.xy) if self.closed else self.xy, axis=0)
        yaw = np.arctan2(tangent[:, 1], tangent[:, 0])
        index = np.clip(np.searchsorted(self.s, self.wrap(s), side="right") - 1, 0, len(yaw) - 1)
        return yaw[index]

    def smoothed_curvature(self, smooth_m: float) -> np.ndarray:
        """``[N]`` signed curvature (1/m) averaged over ``smooth_m`` of track (round the line of a closed one):
        the raw central differences of millimetre coordinates are noisy on straights."""
        kappa = self.curvature()
        width = max(1, int(round(smooth_m / (self.length / len(kappa))))) | 1
        padded = np.concatenate([kappa[-(width // 2):], kappa, kappa[:width // 2]]) if self.closed and width > 1 \
            else np.pad(kappa, width // 2, mode="edge")
        return np.convolve(padded, np.ones(width) / width, mode="valid")

    def curvature(self) -> np.ndarray:
        """``[N]`` signed curvature (1/m, > 0 turning left) at each point, by central differences."""
        yaw = np.unwrap(np.arctan2(*np.diff(self._loop(self.xy) if self.closed else self.xy, axis=0).T[::-1]))
        if self.closed:
            seg = np.diff(self.s)
            dyaw = np.diff(np.concatenate([yaw[-1:] - cv.TWO_PI * round((yaw[-1] - yaw[0]) / cv.TWO_PI), yaw]))
            return dyaw / (0.5 * (seg + np.roll(seg, 1)))
        kappa = np.gradient(yaw, 0.5 * (self.s[1:] + self.s[:-1]))
        return np.concatenate([kappa, kappa[-1:]])

    def project(self, xy: np.ndarray, near_s: float | None = None, window_m: float = 60.0) -> tuple[float, float]:
        """Frenet ``(s, d)`` of a world point ``xy [2]`` (m): arc length of the nearest centre-line point and
        the signed lateral offset (left > 0).

        With ``near_s``, only the centre-line within ``window_m`` of it is searched, so a car is never
        projected onto a part of the track that passes close by (a hairpin's other leg).
        """
        loop = self._loop(self.xy) if self.closed else self.xy
        a, b, s0 = loop[:-1], loop[1:], self.s[:-1]
        if near_s is not None:
            gap = np.abs(self.s[:-1] - float(self.wrap(near_s)))
            keep = np.minimum(gap, self.length - gap) <= window_m if self.closed else gap <= window_m
            a, b, s0 = a[keep], b[keep], s0[keep]
        ab = b - a
        seg = np.linalg.norm(ab, axis=1)
        t = np.clip(((xy - a) * ab).sum(1) / seg**2, 0.0, 1.0)
        dist = np.linalg.norm(a + t[:, None] * ab - xy, axis=1)
        i = int(dist.argmin())
        cross = ab[i, 0] * (xy[1] - a[i, 1]) - ab[i, 1] * (xy[0] - a[i, 0])
        return float(self.wrap(s0[i] + t[i] * seg[i])), float(np.copysign(dist[i], cross))

    def edge(self, side: int) -> np.ndarray:
        """``[N, 2]`` the left (``side`` +1) or right (−1) track edge, beside each centre-line point (m)."""
        if self.closed:
            tangent = np.roll(self.xy, -1, 0) - np.roll(self.xy, 1, 0)
        else:
            tangent = np.gradient(self.xy, axis=0)
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
        return self.xy + normal * (self.w_left if side > 0 else -self.w_right)[:, None]

    def half_width(self, s: float, d: float) -> float:
        """Distance from the centre-line to the edge on the side of ``d`` at ``s`` (m)."""
        return float(self.sample(self.w_left if d >= 0 else self.w_right, s))

    # --- corners -------------------------------------------------------------------------------
    def turns(self, max_radius_m: float = 300.0, smooth_m: float = 20.0, split_ratio: float = 0.6,
              min_angle_deg: float = 20.0) -> list[Turn]:
        """Corners in driving order, from the curvature averaged over ``smooth_m``: each run tighter than
        ``max_radius_m`` turning one way is a corner, split in two where its curvature dips below
        ``split_ratio`` of the smaller peak on either side (two corners linked without a straight), and
        corners turning less than ``min_angle_deg`` are dropped."""
        kappa, smooth = self.curvature(), self.smoothed_curvature(smooth_m)
        n = len(kappa)
        # Scan a closed track from its straightest point, so that no corner wraps around the scan's end.
        offset = int(np.argmin(np.abs(smooth))) if self.closed else 0
        order = (np.arange(n) + offset) % n
        smooth, raw = smooth[order], kappa[order]
        seg = np.diff(self.s)[order] if self.closed else np.append(np.diff(self.s), 0.0)
        sign = np.sign(smooth) * (np.abs(smooth) > 1.0 / max_radius_m)
        turns = []
        for start, end in _split_runs(sign, np.abs(smooth), split_ratio):
            angle = float(np.sum(raw[start:end + 1] * seg[start:end + 1]))
            if abs(np.degrees(angle)) < min_angle_deg:
                continue
            apex = start + int(np.argmax(np.abs(smooth[start:end + 1])))
            turns.append(Turn(float(self.s[order[start]]), float(self.s[order[apex]]), float(self.s[order[end]]),
                              "L" if angle > 0 else "R", angle, float(1.0 / abs(smooth[apex]))))
        return sorted(turns, key=lambda turn: turn.apex_m)

    def with_speed(self, v_ref: np.ndarray) -> Track:
        return Track(self.name, self.xy, self.w_left, self.w_right, self.closed, self.z, v_ref, self.source,
                     self.notes)


def _column(value: object, label: str, name: str, length: int | None = None, width: int | None = None) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TrackError(f"track {name!r}: {label} is not numeric") from None
    expected = (length,) if width is None else (array.shape[0] if array.ndim else -1, width)
    if width is not None and (array.ndim != 2 or array.shape[1] != width):
        raise TrackError(f"track {name!r}: {label} needs shape [N, {width}], got {list(array.shape)}")
    if length is not None and array.shape != expected:
        raise TrackError(f"track {name!r}: {label} has {array.shape[0] if array.ndim else 0} values for "
                         f"{length} centre-line points")
    if not np.isfinite(array).all():
        raise TrackError(f"track {name!r}: {label} holds NaN or infinite values")
    return array


def _self_crossing(loop: np.ndarray, closed: bool) -> tuple[int, int] | None:
    """Indices ``(i, j)`` of two non-adjacent segments of the polyline ``loop [M, 2]`` that intersect, or None.
    A sweep along x: pairs whose x-extents overlap (found by sorting), then their y-extents, then exactly."""
    a, b = loop[:-1], loop[1:]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    count = len(a)
    order = np.argsort(lo[:, 0], kind="stable")
    sorted_lo = lo[order, 0]
    reach = np.searchsorted(sorted_lo, hi[order, 0], side="right")  # later segments starting before mine ends
    span = reach - np.arange(count) - 1
    first = np.repeat(np.arange(count), np.maximum(span, 0))
    second = first + 1 + (np.arange(len(first)) - np.repeat(np.cumsum(np.maximum(span, 0)) - np.maximum(span, 0),
                                                            np.maximum(span, 0)))
    i, j = np.minimum(order[first], order[second]), np.maximum(order[first], order[second])
    keep = (j > i + 1) & ~(closed & (i == 0) & (j == count - 1)) \
        & (lo[i, 1] <= hi[j, 1]) & (hi[i, 1] >= lo[j, 1])
    i, j = i[keep], j[keep]
    hit = np.flatnonzero(_segments_cross(a[i], b[i], a[j], b[j]))
    return (int(i[hit[0]]), int(j[hit[0]])) if len(hit) else None


def _segments_cross(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Whether segments p1–p2 and q1–q2 (``[K, 2]`` each) properly intersect."""
    def side(o: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        a, b = u - o, v - o
        return np.sign(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])
    return (side(p1, p2, q1) * side(p1, p2, q2) < 0) & (side(q1, q2, p1) * side(q1, q2, p2) < 0)


def _split_runs(sign: np.ndarray, magnitude: np.ndarray, ratio: float) -> list[tuple[int, int]]:
    """``(start, end)`` index runs of equal non-zero ``sign``, each split at its interior dips of
    ``magnitude`` below ``ratio`` × the smaller peak on either side."""
    runs, start = [], None
    for i in range(len(sign)):
        if start is None and sign[i] != 0:
            start = i
        if start is not None and (i == len(sign) - 1 or sign[i + 1] != sign[i]):
            runs.extend(_split(start, i, magnitude, ratio))
            start = None
    return runs


def _split(start: int, end: int, magnitude: np.ndarray, ratio: float) -> list[tuple[int, int]]:
    part = magnitude[start:end + 1]
    if len(part) < 3:
        return [(start, end)]
    dips = [i for i in range(1, len(part) - 1) if part[i] <= part[i - 1] and part[i] <= part[i + 1]]
    depth = [part[i] / min(part[:i].max(), part[i + 1:].max()) for i in dips]
    if not dips or min(depth) >= ratio:
        return [(start, end)]
    dip = dips[int(np.argmin(depth))]
    return _split(start, start + dip, magnitude, ratio) + _split(start + dip + 1, end, magnitude, ratio)
