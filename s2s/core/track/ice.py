"""Where ice patches go on a track: deterministic places where a friction change hurts most.

Sites come from the track's corners, sharpest first (largest heading change). Patches alternate between
the **corner entry** (centred where the corner starts: the car is still braking and turning in) and
**mid-corner** (centred at the apex: the car is at its lateral limit). With more patches than corners a second
round gives each corner the other kind, so ``N`` may be up to twice the corner count. A site whose patch
would overlap one already placed is skipped for the next. Each patch spans the full width (plus a margin)
and has an entry and an exit zone where grip ramps between asphalt and ice in a few steps, so the car meets
a friction *transition*, not a wall.
"""

from __future__ import annotations

from dataclasses import dataclass

from s2s.core import conventions as cv
from s2s.core.config import Config, option
from s2s.core.track.track import Track, TrackError


@dataclass(frozen=True)
class IcePatchConfig(Config):
    """Size and grip of the ice patches (``--ice-patches N`` sets how many)."""

    length_m: float = option(40.0, "Length of the full-ice part of each patch along the centre-line.", gt=0)
    zone_m: float = option(10.0, "Length of each entry and exit zone, where grip ramps.", ge=0)
    zone_steps: int = option(3, "Grip steps in each zone (linear between asphalt and ice).", ge=1, le=20)
    mu: float = option(cv.ICE_MU, "Friction on the ice (by default the simulator's ice, which collections since "
                                  "2026-12-17 drive on).", gt=0, le=1)
    margin_m: float = option(2.0, "How far the patches reach beyond each track edge.", ge=0)


@dataclass(frozen=True)
class IceSite:
    """One patch: its full-ice span ``s0..s1`` (m along the centre-line) and where it came from."""

    index: int
    s0: float
    s1: float
    turn: int  # index of the corner in driving order
    kind: str  # "entry" or "mid-corner"

    def span(self, cfg: IcePatchConfig) -> tuple[float, float]:
        """The whole patch, zones included (m)."""
        return self.s0 - cfg.zone_m, self.s1 + cfg.zone_m


def ice_sites(track: Track, count: int, cfg: IcePatchConfig) -> list[IceSite]:
    """``count`` patch sites in driving order (see the module doc for the rule)."""
    turns = track.turns()
    if count < 0:
        raise TrackError(f"--ice-patches {count}: must be 0 or more")
    if count > 2 * len(turns):
        raise TrackError(f"--ice-patches {count}: track {track.name!r} has {len(turns)} corners, so at most "
                         f"{2 * len(turns)} patches")
    by_sharpness = sorted(range(len(turns)), key=lambda i: -abs(turns[i].angle_rad))
    candidates = [(i, "entry" if (rank + round_) % 2 == 0 else "mid-corner")
                  for round_ in (0, 1) for rank, i in enumerate(by_sharpness)]
    placed: list[IceSite] = []
    for turn, kind in candidates:
        if len(placed) == count:
            break
        centre = turns[turn].start_m if kind == "entry" else turns[turn].apex_m
        site = IceSite(0, centre - cfg.length_m / 2, centre + cfg.length_m / 2, turn, kind)
        if not any(_overlap(site.span(cfg), other.span(cfg), track) for other in placed):
            placed.append(site)
    if len(placed) < count:
        raise TrackError(f"--ice-patches {count}: only {len(placed)} fit on track {track.name!r} without "
                         f"overlapping (patch {cfg.length_m:g} m + zones {cfg.zone_m:g} m)")
    ordered = sorted(placed, key=lambda site: track.wrap(site.s0))
    return [IceSite(k, site.s0, site.s1, site.turn, site.kind) for k, site in enumerate(ordered)]


def _overlap(a: tuple[float, float], b: tuple[float, float], track: Track) -> bool:
    shift = track.length if track.closed else 0.0
    return any(a[0] < b[1] + k * shift and b[0] + k * shift < a[1] for k in (-1, 0, 1))
