"""Plane geometry shared by surfaces, tracks and scenes: polylines, arc length, polygons (world frame, m)."""

from __future__ import annotations

import numpy as np


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative distance along a polyline ``[N, 2]`` → ``[N]``, starting at 0 (m)."""
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def offset_polyline(points: np.ndarray, offset: float) -> np.ndarray:
    """Shift a polyline ``[N, 2]`` sideways by ``offset`` metres (> 0 = to the left of travel)."""
    tangent = np.gradient(points, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    return points + offset * normal


def span_polygon(centre: np.ndarray, s0: float, s1: float, d0: float, d1: float, step: float = 1.0) -> np.ndarray:
    """The band ``s0 ≤ s ≤ s1``, ``d0 ≤ d ≤ d1`` along a centre-line ``[N, 2]`` as a polygon ``[M, 2]``.

    ``s`` is arc length along the centre-line, ``d`` the signed lateral offset (left > 0), both in metres.
    """
    if not (s1 > s0 and d1 > d0):
        raise ValueError(f"span needs s0 < s1 and d0 < d1, got s {s0}..{s1}, d {d0}..{d1}")
    s = arc_length(centre)
    samples = np.linspace(s0, s1, max(2, int(np.ceil((s1 - s0) / step)) + 1))
    band = np.stack([np.interp(samples, s, centre[:, 0]), np.interp(samples, s, centre[:, 1])], axis=1)
    return np.concatenate([offset_polyline(band, d0), offset_polyline(band, d1)[::-1]])


def point_in_polygon(x: float, y: float, polygon: np.ndarray) -> bool:
    """Even-odd rule for a simple polygon ``[M, 2]`` (either orientation); points on an edge may go either way."""
    inside = False
    xs, ys = polygon[:, 0], polygon[:, 1]
    x_prev, y_prev = xs[-1], ys[-1]
    for xi, yi in zip(xs, ys):
        if (yi > y) != (y_prev > y) and x < (x_prev - xi) * (y - yi) / (y_prev - yi) + xi:
            inside = not inside
        x_prev, y_prev = xi, yi
    return inside


def boxes_overlap(a: tuple, b: tuple) -> object:
    """Separating-axis test of 2-D oriented boxes, batched by broadcasting (numpy arrays or torch tensors).

    Each box is ``(cx, cy, cos_yaw, sin_yaw, half_length, half_width)`` in one metric frame; all entries
    broadcast against each other. Two convex boxes are disjoint exactly when their projections separate on
    one of the four box axes, so the test is exact. Returns a boolean array of the broadcast shape.
    """
    ax, ay, ac, as_, al, aw = a
    bx, by, bc, bs, bl, bw = b
    dx, dy = bx - ax, by - ay
    overlap = None
    for ux, uy in ((ac, as_), (-as_, ac), (bc, bs), (-bs, bc)):  # the two axes of each box
        reach_a = al * abs(ac * ux + as_ * uy) + aw * abs(-as_ * ux + ac * uy)
        reach_b = bl * abs(bc * ux + bs * uy) + bw * abs(-bs * ux + bc * uy)
        on_axis = abs(dx * ux + dy * uy) <= reach_a + reach_b
        overlap = on_axis if overlap is None else overlap & on_axis
    return overlap


def segment_boxes(segments: object, half_thickness: float) -> tuple:
    """Road-edge segments ``[..., 4]`` (x0, y0, x1, y1) as thin boxes for :func:`boxes_overlap`: centred on
    the segment, along it, ``half_thickness`` metres to each side (GPUDrive uses 0.1 m walls)."""
    x0, y0, x1, y1 = (segments[..., i] for i in range(4))
    dx, dy = x1 - x0, y1 - y0
    length = (dx * dx + dy * dy) ** 0.5
    safe = length + (length == 0) * 1.0  # a zero-length segment keeps an arbitrary axis
    return (x0 + x1) / 2, (y0 + y1) / 2, dx / safe, dy / safe, length / 2, half_thickness + 0 * length


def nearest_on_polyline(points: np.ndarray, polyline: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """For each of ``points [M, 2]`` (m), the nearest point on ``polyline [N, 2]`` (m; ``closed``: its last
    point joins its first) and the distance to it: ``([M, 2], [M])``. Brute force over segments, in chunks."""
    a = np.asarray(polyline, dtype=np.float64)
    b = np.roll(a, -1, axis=0) if closed else a[1:]
    a = a if closed else a[:-1]
    ab = b - a
    length2 = np.maximum(np.sum(ab**2, axis=1), 1e-12)
    pts = np.asarray(points, dtype=np.float64)
    nearest, distance = np.empty_like(pts), np.empty(len(pts))
    for start in range(0, len(pts), 256):
        chunk = pts[start:start + 256, None, :]
        w = np.clip(np.sum((chunk - a) * ab, axis=2) / length2, 0.0, 1.0)
        foot = a + w[..., None] * ab
        gap = np.linalg.norm(chunk - foot, axis=2)
        best = np.argmin(gap, axis=1)
        rows = np.arange(len(best))
        nearest[start:start + 256], distance[start:start + 256] = foot[rows, best], gap[rows, best]
    return nearest, distance
