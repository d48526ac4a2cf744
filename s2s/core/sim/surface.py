"""Where the road is asphalt and where it is ice: a flat plane with patches, queried per wheel.

A patch is a polygon in the world frame, or a band given as ``(s, d)`` spans along a centre-line (converted
to a polygon once). Queries return the surface id of :mod:`s2s.core.conventions` (asphalt 0, ice 1); the
coefficients of each surface are a :class:`SurfaceTypes` config, so μ and the tyre's curve are tunable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from s2s.core import conventions as cv
from s2s.core.config import Config, option
from s2s.core.geometry import point_in_polygon, span_polygon
from s2s.core.sim.tyre import SurfaceType


@dataclass(frozen=True)
class SurfaceTypes(Config):
    """Tyre-road coefficients per surface label."""

    asphalt: SurfaceType = option(default_factory=lambda: SurfaceType(mu=cv.ASPHALT_MU, b=10.0, c=1.9, e=0.97),
                                  doc="Dry asphalt (μ 1.0).")
    ice: SurfaceType = option(default_factory=lambda: SurfaceType(mu=cv.ICE_MU, b=4.0, c=2.0, e=1.0),
                              doc="Ice (μ 0.3, BeamNG's ice relative to its asphalt): lower grip and a much "
                                  "softer tyre curve.")

    def by_id(self) -> tuple[SurfaceType, ...]:
        """Coefficients indexed by surface id (conventions.SURFACES order)."""
        return tuple(getattr(self, name) for name in cv.SURFACES)


@dataclass(frozen=True)
class Patch:
    """A region of one surface: ``polygon`` ``[M, 2]`` world x, y in metres.

    ``coefficients`` overrides the surface type's tyre coefficients inside this patch (a transition zone
    of partial grip at a patch's entry, say); the label stays ``surface``.
    """

    polygon: np.ndarray
    surface: int = cv.ICE
    coefficients: SurfaceType | None = None
    bbox: tuple[float, float, float, float] = field(init=False)

    def __post_init__(self) -> None:
        poly = np.asarray(self.polygon, dtype=np.float64)
        if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3 or not np.isfinite(poly).all():
            raise ValueError(f"a patch polygon needs at least 3 finite (x, y) points, got shape {poly.shape}")
        object.__setattr__(self, "polygon", poly)
        object.__setattr__(self, "bbox", (poly[:, 0].min(), poly[:, 1].min(), poly[:, 0].max(), poly[:, 1].max()))

    @classmethod
    def span(cls, centre: np.ndarray, s0: float, s1: float, d0: float, d1: float, surface: int = cv.ICE,
             coefficients: SurfaceType | None = None) -> Patch:
        """A band along a centre-line ``[N, 2]``: arc length ``s0..s1``, lateral offset ``d0..d1`` (m)."""
        return cls(span_polygon(np.asarray(centre, dtype=np.float64), s0, s1, d0, d1), surface, coefficients)

    def contains(self, x: float, y: float) -> bool:
        x0, y0, x1, y1 = self.bbox
        return x0 <= x <= x1 and y0 <= y <= y1 and point_in_polygon(x, y, self.polygon)


class SurfaceMap:
    """The surface id at any world point: the last patch containing it, else the base surface."""

    CELL_M = 25.0  # bucket size of the lookup grid: each query tests only the patches overlapping its cell

    def __init__(self, patches: list[Patch] | tuple[Patch, ...] = (), base: int = cv.ASPHALT,
                 types: SurfaceTypes | None = None):
        self.patches = tuple(patches)
        self.base = base
        self.types = types or SurfaceTypes()
        self._coefficients = self.types.by_id()
        # Patch indices per grid cell, ascending; patches too large to bucket are always tested.
        self._grid: dict[tuple[int, int], list[int]] = {}
        self._huge: list[int] = []
        for index, patch in enumerate(self.patches):
            x0, y0, x1, y1 = (math.floor(v / self.CELL_M) for v in patch.bbox)
            if (x1 - x0 + 1) * (y1 - y0 + 1) > 10_000:
                self._huge.append(index)
                continue
            for i in range(x0, x1 + 1):
                for j in range(y0, y1 + 1):
                    self._grid.setdefault((i, j), []).append(index)

    def surface_at(self, x: float, y: float) -> int:
        """Surface id at world ``(x, y)`` (m); where patches overlap, the later one wins."""
        return self.grip_at(x, y)[0]

    def grip_at(self, x: float, y: float) -> tuple[int, SurfaceType]:
        """Surface id and tyre coefficients at world ``(x, y)`` (m); where patches overlap, the later wins."""
        candidates = self._grid.get((math.floor(x / self.CELL_M), math.floor(y / self.CELL_M)), [])
        if self._huge:
            candidates = sorted(candidates + self._huge)
        for index in reversed(candidates):
            patch = self.patches[index]
            if patch.contains(x, y):
                return patch.surface, patch.coefficients or self._coefficients[patch.surface]
        return self.base, self._coefficients[self.base]

    def coefficients(self, surface: int) -> SurfaceType:
        return self._coefficients[surface]

    def to_json(self) -> dict[str, Any]:
        """JSON-ready description (stored with datasets and drawn in logs)."""
        return {
            "base": cv.SURFACES[self.base],
            "types": self.types.to_dict(),
            "patches": [{"surface": cv.SURFACES[p.surface], "polygon": p.polygon.round(3).tolist(),
                         **({"coefficients": p.coefficients.to_dict()} if p.coefficients else {})}
                        for p in self.patches],
        }
