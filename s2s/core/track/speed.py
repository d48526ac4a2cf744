"""A reference speed profile for a car on a track, from the centre-line's curvature.

The classic quasi-steady-state lap: the corner speed where lateral acceleration reaches its limit,
``v = sqrt(a_lat / |κ|)``, capped at a top speed; then a forward pass limits acceleration and a backward pass
limits braking, ``v_{i+1}² ≤ v_i² + 2·a·Δs``. On a closed track both passes run over the lap twice so the
profile is periodic (the speed at the line does not depend on where the passes start).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2s.core.config import Config, option
from s2s.core.errors import ConfigError
from s2s.core.track.track import Track

G = 9.81


@dataclass(frozen=True)
class SpeedProfileConfig(Config):
    """Limits of the reference lap. Lateral acceleration is ``lateral_fraction · μ · g``."""

    mu: float = option(1.0, "Tyre-road friction the profile plans for (the simulator's asphalt μ).", gt=0, le=2)
    lateral_fraction: float = option(0.5, "Share of μ·g used in corners: 0.5 leaves half the grip in reserve "
                                          "for tracking errors and, on ice, for nothing.", gt=0, le=1)
    accel_mps2: float = option(2.5, "Acceleration limit (the training scenes accelerate at up to 2.5 m/s²).",
                               gt=0, le=10)
    brake_mps2: float = option(4.0, "Braking limit (the training scenes brake at up to 4 m/s²).", gt=0, le=12)
    max_speed_mps: float = option(35.0, "Top speed of the profile (training highways reach 38 m/s).", gt=0, le=80)
    min_speed_mps: float = option(5.0, "Floor of the profile, so the reference never stops.", gt=0)
    curvature_smoothing_m: float = option(15.0, "Window of the moving average applied to the curvature, so "
                                                "one noisy point cannot set a corner's speed.", ge=0)

    def validate(self) -> None:
        if self.min_speed_mps >= self.max_speed_mps:
            raise ConfigError(f"SpeedProfileConfig.min_speed_mps = {self.min_speed_mps}: must be below "
                              f"max_speed_mps ({self.max_speed_mps})")


def speed_profile(track: Track, cfg: SpeedProfileConfig, scale: float = 1.0) -> np.ndarray:
    """``[N]`` reference speed (m/s) at each centre-line point, times ``scale``."""
    kappa = np.abs(track.curvature())
    n = len(kappa)
    width = max(1, int(round(cfg.curvature_smoothing_m / (track.length / n)))) | 1
    if width > 1:
        pad = width // 2
        padded = np.concatenate([kappa[-pad:], kappa, kappa[:pad]]) if track.closed else np.pad(kappa, pad, "edge")
        kappa = np.convolve(padded, np.ones(width) / width, mode="valid")
    a_lat = cfg.lateral_fraction * cfg.mu * G
    v = np.minimum(np.sqrt(a_lat / np.maximum(kappa, 1e-9)), cfg.max_speed_mps)
    ds = np.diff(track.s)
    laps = 2 if track.closed else 1
    v = _limit(v, ds, cfg.accel_mps2, laps)
    v = _limit(v[::-1], np.roll(ds, 1)[::-1] if track.closed else ds[::-1], cfg.brake_mps2, laps)[::-1]
    return np.maximum(v, cfg.min_speed_mps) * scale


def _limit(v: np.ndarray, ds: np.ndarray, accel: float, laps: int) -> np.ndarray:
    """Forward pass: ``v[i+1]² ≤ v[i]² + 2·accel·ds[i]`` (``ds[i]`` from point i to i+1), ``laps`` times round."""
    v = v.copy()
    n = len(v)
    for k in range(1, laps * n if laps > 1 else n):
        i, j = (k - 1) % n, k % n
        v[j] = min(v[j], np.sqrt(v[i] ** 2 + 2 * accel * ds[i]))
    return v


def lap_time(track: Track, v: np.ndarray) -> float:
    """Seconds to drive the track at the profile ``v [N]`` (m/s), trapezoidal in 1/v."""
    loop = np.concatenate([v, v[:1]]) if track.closed else v
    return float(np.sum(np.diff(track.s) * 0.5 * (1 / loop[:-1] + 1 / loop[1:])))
