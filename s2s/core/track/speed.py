"""A reference speed profile for a car on a track, from the centre-line's curvature.

The classic quasi-steady-state lap: the corner speed where lateral acceleration reaches its limit,
``v = sqrt(a_lat / |κ|)``, capped at a top speed; then a forward pass limits acceleration and a backward pass
limits braking, ``v_{i+1}² ≤ v_i² + 2·a·Δs``. On a closed track both passes run over the lap twice so the
profile is periodic (the speed at the line does not depend on where the passes start).

Two named sets of limits (:data:`PROFILES`, docs/deploy.md "Reference lap"):

    race-envelope  the default: calibrated to the envelope of the recorded fastest lap the paper uses as its
                   reference (a race car's 160.4 s lap of Putnam: top speed 28.0 m/s, mean 17.7 m/s, lateral
                   acceleration below 0.45 g). On Putnam it gives 159.9 s, 28.0 m/s, 17.6 m/s, 0.29 g.
    grip-limit     half the asphalt grip in every corner and 35 m/s on the straights (115.4 s on Putnam):
                   faster than the recorded lap, and more than a pure-pursuit expert can track at T4.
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
    lateral_fraction: float = option(0.23, "Share of μ·g used in corners (0.23: the recorded race lap's "
                                           "envelope; the grip-limit profile uses 0.5).", gt=0, le=1)
    accel_mps2: float = option(1.5, "Acceleration limit (the recorded lap's envelope; grip-limit: 2.5 m/s²).",
                               gt=0, le=10)
    brake_mps2: float = option(4.0, "Braking limit (the training scenes brake at up to 4 m/s²).", gt=0, le=12)
    max_speed_mps: float = option(28.0, "Top speed (the recorded lap's 28 m/s; grip-limit: 35 m/s).", gt=0, le=80)
    min_speed_mps: float = option(5.0, "Floor of the profile, so the reference never stops.", gt=0)
    curvature_smoothing_m: float = option(15.0, "Window of the moving average applied to the curvature, so "
                                                "one noisy point cannot set a corner's speed.", ge=0)

    def validate(self) -> None:
        if self.min_speed_mps >= self.max_speed_mps:
            raise ConfigError(f"SpeedProfileConfig.min_speed_mps = {self.min_speed_mps}: must be below "
                              f"max_speed_mps ({self.max_speed_mps})")


PROFILES = {
    "race-envelope": SpeedProfileConfig(),
    "grip-limit": SpeedProfileConfig(lateral_fraction=0.5, accel_mps2=2.5, max_speed_mps=35.0),
}


def profile_name(cfg: SpeedProfileConfig) -> str:
    """The name of ``cfg`` in :data:`PROFILES`, or ``custom``."""
    return next((name for name, limits in PROFILES.items() if limits == cfg), "custom")


def speed_profile(track: Track, cfg: SpeedProfileConfig, scale: float = 1.0,
                  mu: np.ndarray | None = None) -> np.ndarray:
    """``[N]`` reference speed (m/s) at each centre-line point, times ``scale``.

    ``mu [N]`` (optional) is the friction at each point in place of ``cfg.mu``: the lateral and the braking
    limits scale with it (a profile that knows where the ice is)."""
    kappa = np.abs(track.curvature())
    n = len(kappa)
    width = max(1, int(round(cfg.curvature_smoothing_m / (track.length / n)))) | 1
    if width > 1:
        pad = width // 2
        padded = np.concatenate([kappa[-pad:], kappa, kappa[:pad]]) if track.closed else np.pad(kappa, pad, "edge")
        kappa = np.convolve(padded, np.ones(width) / width, mode="valid")
    grip = np.full(len(kappa), cfg.mu) if mu is None else np.asarray(mu, dtype=np.float64)
    a_lat = cfg.lateral_fraction * grip * G
    v = np.minimum(np.sqrt(a_lat / np.maximum(kappa, 1e-9)), cfg.max_speed_mps)
    ds = np.diff(track.s)
    laps = 2 if track.closed else 1
    v = _limit(v, ds, cfg.accel_mps2 * np.minimum(grip / cfg.mu, 1.0), laps)
    brake = (cfg.brake_mps2 * np.minimum(grip / cfg.mu, 1.0))[::-1]
    v = _limit(v[::-1], np.roll(ds, 1)[::-1] if track.closed else ds[::-1], brake, laps)[::-1]
    return np.maximum(v, cfg.min_speed_mps) * scale


def _limit(v: np.ndarray, ds: np.ndarray, accel: np.ndarray, laps: int) -> np.ndarray:
    """Forward pass: ``v[i+1]² ≤ v[i]² + 2·accel[i]·ds[i]`` (``ds[i]`` from point i to i+1; ``accel [N]`` in
    m/s², at point i), ``laps`` times round."""
    v = v.copy()
    n = len(v)
    for k in range(1, laps * n if laps > 1 else n):
        i, j = (k - 1) % n, k % n
        v[j] = min(v[j], np.sqrt(v[i] ** 2 + 2 * accel[i] * ds[i]))
    return v


def lap_time(track: Track, v: np.ndarray) -> float:
    """Seconds to drive the track at the profile ``v [N]`` (m/s), trapezoidal in 1/v."""
    loop = np.concatenate([v, v[:1]]) if track.closed else v
    return float(np.sum(np.diff(track.s) * 0.5 * (1 / loop[:-1] + 1 / loop[1:])))
