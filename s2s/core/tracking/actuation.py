"""From the policy's action to the command the car gets: the speed-dependent steering envelope.

The policy's steering output a ∈ [-1, 1] is scaled to the range the car can use at its speed: the command is
δ = a · limit(v), where limit(v) is the normalised road-wheel angle whose *kinematic* lateral acceleration
v²·tan(limit·δ_max)/L is ``lateral_g`` g (1 at low speed: full lock). The learned env and a deployment apply
the same envelope, recorded in the policy bundle, so the previous command a policy observes, the one the
dynamics model sees and the one the car gets are the same.

Why: beyond its tyres' peak the PyBullet car does not turn harder, it slides (at 30 m/s a held δ = 0.15 turns
it at 1.5 g for 0.3 s, then it spins), and the kinematic bicycle, which caps its turn at the grip limit, made
such commands harmless — its policies steered ±0.3–0.6 on straights at 20–27 m/s and spun the car within 100 m.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from s2s.core import conventions as cv
from s2s.core.config import Config, option

G = 9.81  # m/s²
STEER = cv.ACTION.index("delta")


@dataclass(frozen=True)
class SteeringEnvelope(Config):
    """How hard the policy may steer at speed (docs/train.md)."""

    lateral_g: float = option(0.0, "Full-scale steering at speed v is the angle whose kinematic lateral "
                                   "acceleration is this many g (0 = full lock at every speed).", ge=0, le=100)
    wheelbase_m: float = option(2.7, "Wheelbase L of the car the policy drives (m).", gt=0, le=20)
    max_steer_rad: float = option(0.6, "Its road-wheel angle at |δ| = 1 (rad).", gt=0, le=1.6)

    def limit(self, speed: torch.Tensor) -> torch.Tensor:
        """``[N]`` normalised steering limit in (0, 1] at ``speed [N]`` (m/s)."""
        if self.lateral_g <= 0:
            return torch.ones_like(speed)
        v2 = speed.clamp_min(1.0) ** 2
        return (torch.atan(self.lateral_g * G * self.wheelbase_m / v2) / self.max_steer_rad).clamp_max(1.0)

    def command(self, action: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """``[N, 2]`` command (conventions.ACTION) for the policy's ``action [N, 2]`` in [-1, 1] at ``speed [N]``."""
        action = action.clamp(-1.0, 1.0)
        if self.lateral_g <= 0:
            return action
        scale = torch.ones_like(action)
        scale[:, STEER] = self.limit(speed)
        return action * scale

    @classmethod
    def from_bundle(cls, info: dict[str, Any], source: str = "policy") -> SteeringEnvelope:
        """The envelope a policy bundle records (none in bundles written before it existed)."""
        return cls.from_dict(info.get("steering", {}), source=f"{source} steering")
