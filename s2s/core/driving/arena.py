"""Surface layouts of the collection arena: all asphalt, all ice, or asphalt with ice patches (mixed)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from s2s.core import conventions as cv
from s2s.core.config import Config, option
from s2s.core.sim import Patch, SurfaceMap, SurfaceTypes

LAYOUTS: tuple[str, ...] = ("asphalt", "ice", "mixed")


@dataclass(frozen=True)
class MixedLayoutConfig(Config):
    """Ice patches of the mixed layout: a grid of cells, each holding a rotated ice rectangle or not."""

    cell_m: float = option(70.0, "Grid cell size; at most one patch per cell.", gt=5)
    ice_probability: float = option(0.5, "Chance that a cell holds an ice patch.", ge=0, le=1)
    patch_size_m: tuple[float, float] = option((30.0, 60.0), "Range of patch side lengths.")


def surface_layout(layout: str, arena_m: float, rng: np.random.Generator, mixed: MixedLayoutConfig,
                   types: SurfaceTypes) -> SurfaceMap:
    """The surface map of one layout; ``mixed`` patches are drawn from ``rng`` so a seed fixes them."""
    if layout == "asphalt":
        return SurfaceMap(types=types)
    if layout == "ice":
        return SurfaceMap(base=cv.ICE, types=types)
    if layout != "mixed":
        raise ValueError(f"unknown surface layout {layout!r}; expected one of {', '.join(LAYOUTS)}")
    half = arena_m / 2
    centres = np.arange(-half + mixed.cell_m / 2, half, mixed.cell_m)
    patches = []
    for cx in centres:
        for cy in centres:
            if rng.random() >= mixed.ice_probability:
                continue
            w, h = rng.uniform(*mixed.patch_size_m, 2)
            angle = rng.uniform(0, math.pi)
            corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
            rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
            patches.append(Patch(corners @ rot.T + [cx, cy], cv.ICE))
    return SurfaceMap(patches, types=types)
