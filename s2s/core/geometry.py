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
