"""Ice patches on the simulator's surface map, from the sites :mod:`s2s.core.track.ice` chose."""

from __future__ import annotations

import numpy as np

from s2s.core import conventions as cv
from s2s.core.sim.surface import Patch, SurfaceMap, SurfaceTypes
from s2s.core.sim.tyre import SurfaceType
from s2s.core.track.ice import IcePatchConfig, IceSite
from s2s.core.track.track import Track


def ice_surface_map(track: Track, sites: list[IceSite], cfg: IcePatchConfig, types: SurfaceTypes) -> SurfaceMap:
    """Asphalt everywhere, ice (μ = ``cfg.mu``) on each site's span, and in each entry and exit zone
    ``cfg.zone_steps`` bands whose coefficients step linearly from asphalt to ice.

    A zone band is labelled ice once its grip is nearer ice than asphalt (what the oracle label reports)."""
    ice = SurfaceType(mu=cfg.mu, b=types.ice.b, c=types.ice.c, e=types.ice.e)
    centre = np.vstack([track.xy, track.xy[:1]]) if track.closed else track.xy
    d_left = float(track.w_left.max()) + cfg.margin_m
    d_right = float(track.w_right.max()) + cfg.margin_m
    patches = []
    for site in sites:
        bands = [(site.s0, site.s1, ice)]
        step = cfg.zone_m / cfg.zone_steps
        for k in range(cfg.zone_steps if cfg.zone_m > 0 else 0):
            grip = _blend(types.asphalt, ice, (k + 1) / (cfg.zone_steps + 1))
            bands.append((site.s0 - cfg.zone_m + k * step, site.s0 - cfg.zone_m + (k + 1) * step, grip))
            bands.append((site.s1 + cfg.zone_m - (k + 1) * step, site.s1 + cfg.zone_m - k * step, grip))
        for s0, s1, grip in bands:
            label = cv.ICE if abs(grip.mu - ice.mu) <= abs(grip.mu - types.asphalt.mu) else cv.ASPHALT
            patches.extend(_band(centre, track, s0, s1, -d_right, d_left, label, grip))
    return SurfaceMap(patches, base=cv.ASPHALT, types=SurfaceTypes(asphalt=types.asphalt, ice=ice))


def _band(centre: np.ndarray, track: Track, s0: float, s1: float, d0: float, d1: float, label: int,
          grip: SurfaceType) -> list[Patch]:
    """One band, split in two where a closed track's start line cuts it."""
    if track.closed:
        a, b = float(track.wrap(s0)), float(track.wrap(s0)) + (s1 - s0)
        if b > track.length:
            return [Patch.span(centre, a, track.length, d0, d1, label, grip),
                    Patch.span(centre, 0.0, b - track.length, d0, d1, label, grip)]
        return [Patch.span(centre, a, b, d0, d1, label, grip)]
    return [Patch.span(centre, max(s0, 0.0), min(s1, track.length), d0, d1, label, grip)]


def _blend(a: SurfaceType, b: SurfaceType, w: float) -> SurfaceType:
    """Coefficients ``w`` of the way from ``a`` to ``b``."""
    return SurfaceType(mu=a.mu + w * (b.mu - a.mu), b=a.b + w * (b.b - a.b), c=a.c + w * (b.c - a.c),
                       e=a.e + w * (b.e - a.e))
