"""Surface label σ per agent and step: asphalt, ice, a random asphalt↔ice schedule, or ice from a time on."""

from __future__ import annotations

import re
from dataclasses import dataclass

import torch

from s2s.core import conventions as cv

_ICE_FROM = re.compile(r"ice-from-(\d+(?:\.\d+)?)s")
MODES = "asphalt, ice, mixed or ice-from-<seconds>s (e.g. ice-from-3s)"


@dataclass(frozen=True)
class SurfaceSchedule:
    """``mode``: ``asphalt``; ``ice``; ``mixed`` — each agent's episode starts on ice with probability
    ``ice_start``, then switches with constant hazards whose mean stays are ``mean_asphalt_s`` /
    ``mean_ice_s``; ``ice-from-<t>s`` — asphalt until scene time t, ice after (the turning evaluation)."""

    mode: str = "asphalt"
    ice_start: float = 0.3
    mean_asphalt_s: float = 4.0
    mean_ice_s: float = 3.0

    def __post_init__(self) -> None:
        if self.mode not in ("asphalt", "ice", "mixed") and not _ICE_FROM.fullmatch(self.mode):
            raise ValueError(f"surface schedule {self.mode!r}: use {MODES}")

    def initial(self, scene_time: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """Labels ``[N]`` (long) at the first control step, reached at ``scene_time [N]`` (s)."""
        if self.mode == "mixed":
            return (torch.rand(scene_time.shape, generator=generator, device=scene_time.device)
                    < self.ice_start).long()
        fixed = torch.full(scene_time.shape, cv.ICE if self.mode == "ice" else cv.ASPHALT,
                           device=scene_time.device, dtype=torch.long)
        return self.advance(fixed, scene_time, 0.0, generator)

    def advance(self, surface: torch.Tensor, scene_time: torch.Tensor, dt: float,
                generator: torch.Generator) -> torch.Tensor:
        """Labels for the next step from the current ``surface [N]`` and the scene time ``[N]`` (s) reached."""
        if self.mode == "mixed":
            hazard = torch.where(surface == cv.ICE, dt / self.mean_ice_s, dt / self.mean_asphalt_s)
            flip = torch.rand(surface.shape, generator=generator, device=surface.device) < hazard
            return torch.where(flip, 1 - surface, surface)
        match = _ICE_FROM.fullmatch(self.mode)
        if match:
            return (scene_time >= float(match.group(1)) - 1e-6).long()
        return surface
