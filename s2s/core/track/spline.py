"""Smooth curves through noisy, irregularly spaced points: a penalised cubic B-spline (P-spline).

Eilers & Marx's P-spline: cubic B-splines on uniform knots, fitted by least squares with a penalty on the
second differences of the coefficients. Uniform knots keep the fit well posed where the data are sparse
(a GPS trace of a straight may have one point every 200 m): there the penalty makes the curve straight
instead of letting it wiggle between points.
"""

from __future__ import annotations

import numpy as np

from s2s.core.geometry import arc_length


def _basis(u: np.ndarray, knots: int, period: float, closed: bool) -> np.ndarray:
    """``[len(u), C]`` cubic B-spline basis at parameters ``u``; ``C = knots`` (periodic) or ``knots + 3``."""
    h = period / knots
    j = np.minimum(np.floor(u / h).astype(int), knots - 1)
    t = u / h - j
    weights = np.stack([(1 - t) ** 3, 3 * t**3 - 6 * t**2 + 4, -3 * t**3 + 3 * t**2 + 3 * t + 1, t**3], 1) / 6
    count = knots if closed else knots + 3
    basis = np.zeros((len(u), count))
    for k in range(4):
        column = (j + k) % knots if closed else j + k
        np.add.at(basis, (np.arange(len(u)), column), weights[:, k])
    return basis


def _second_difference(count: int, closed: bool) -> np.ndarray:
    eye = np.eye(count)
    if closed:
        return np.roll(eye, -1, 1) - 2 * eye + np.roll(eye, 1, 1)
    return eye[2:] - 2 * eye[1:-1] + eye[:-2]


def fit_curve(points: np.ndarray, closed: bool, knot_spacing: float, smoothing: float,
              step: float = 1.0) -> np.ndarray:
    """Fit a P-spline through ``points [N, D]`` (metres; columns x, y, then any others) and resample it.

    The parameter is the chord length of the x, y columns. ``knot_spacing`` (m) sets the finest detail the
    curve can have; ``smoothing`` (dimensionless, ≥ 0) trades closeness against curvature. Returns
    ``[M, D]`` points spaced ``≈ step`` metres along the fitted x, y curve: for a closed curve the
    last point is not repeated and the spacing is exactly ``length / M``.
    """
    pts = np.asarray(points, dtype=np.float64)
    loop = np.vstack([pts, pts[:1]]) if closed else pts
    u = arc_length(loop[:, :2])
    period = u[-1]
    knots = max(4, int(round(period / knot_spacing)))
    fit_u, fit_pts = (u[:-1], pts) if closed else (u, pts)
    basis = _basis(np.minimum(fit_u, np.nextafter(period, 0)), knots, period, closed)
    penalty = _second_difference(basis.shape[1], closed)
    coef = np.linalg.solve(basis.T @ basis + smoothing * penalty.T @ penalty, basis.T @ fit_pts)
    # Evaluate finely, then resample by arc length of the fitted curve itself.
    fine_u = np.linspace(0.0, period, max(8, int(period / 0.1)) + 1)
    fine = _basis(np.minimum(fine_u, np.nextafter(period, 0)), knots, period, closed) @ coef
    if closed:
        fine[-1] = fine[0]
    s = arc_length(fine[:, :2])
    count = max(2, int(round(s[-1] / step)))
    targets = np.arange(count) * (s[-1] / count) if closed else np.linspace(0.0, s[-1], count + 1)
    return np.stack([np.interp(targets, s, fine[:, i]) for i in range(pts.shape[1])], 1)
