"""What every dynamics model shares: its rebuild spec, normalisation buffers and the call interface."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from torch import nn

from s2s.core import conventions as cv

G = 9.81


# A model's state beyond these (or not finite) is a numerical fault: rl.env.EnvSettings' defaults, and what
# transfer.learned_car holds a car at.
MAX_SPEED_MPS, MAX_YAW_RATE = 80.0, 6.0

@dataclass(frozen=True)
class VehicleConstants:
    """Known facts about the car a model may use (physics-based families)."""

    mass_kg: float = 1500.0
    cg_to_front_m: float = 1.2
    wheelbase_m: float = 2.7
    max_steer_rad: float = 0.6

    @property
    def cg_to_rear_m(self) -> float:
        return self.wheelbase_m - self.cg_to_front_m


@dataclass(frozen=True)
class ModelSpec:
    """Everything needed to rebuild a model (its weights and buffers come from the state dict)."""

    family: str
    horizon: int = 12
    dt: float = 0.1
    d_model: int = 64
    layers: int = 2
    heads: int = 4
    hidden: int = 64
    vehicle: VehicleConstants = field(default_factory=VehicleConstants)

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "layouts": {"history": cv.HISTORY.as_dict(), "action": cv.ACTION.as_dict(),
                                            "delta": cv.DELTA.as_dict()}}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelSpec:
        data = {k: v for k, v in data.items() if k != "layouts"}
        return cls(**{**data, "vehicle": VehicleConstants(**data.get("vehicle", {}))})


class DynamicsModel(nn.Module):
    """``forward(history [B, H, 11], action [B, 2], surface [B] long | None) → delta [B, 6]`` (SI units).

    ``history`` rows follow ``conventions.HISTORY`` (oldest first), ``action`` is the command about to be
    held, ``surface`` the label at the current step (used only by conditional families), the output the
    body-frame delta ``conventions.DELTA`` of the next step. Statistics for normalising inputs and targets
    are buffers, filled by :meth:`set_statistics` from the training split and saved with the weights.
    """

    conditional = False

    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.spec = spec
        self.register_buffer("history_mean", torch.zeros(len(cv.HISTORY)))
        self.register_buffer("history_std", torch.ones(len(cv.HISTORY)))
        self.register_buffer("delta_mean", torch.zeros(len(cv.DELTA)))
        self.register_buffer("delta_std", torch.ones(len(cv.DELTA)))

    def set_statistics(self, history_rows: torch.Tensor, deltas: torch.Tensor) -> None:
        """Per-feature mean and std over training rows ``[N, 11]`` and targets ``[N, 6]``."""
        self.history_mean.copy_(history_rows.mean(0))
        self.history_std.copy_(history_rows.std(0).clamp_min(1e-6))
        self.delta_mean.copy_(deltas.mean(0))
        self.delta_std.copy_(deltas.std(0).clamp_min(1e-6))

    def normalized_history(self, history: torch.Tensor) -> torch.Tensor:
        return (history - self.history_mean) / self.history_std

    def normalized_delta(self, delta: torch.Tensor) -> torch.Tensor:
        """Targets and predictions are compared in these units (the training loss is MSE here)."""
        return (delta - self.delta_mean) / self.delta_std

    def denormalized_delta(self, z: torch.Tensor) -> torch.Tensor:
        return z * self.delta_std + self.delta_mean

    def forward(self, history: torch.Tensor, action: torch.Tensor,
                surface: torch.Tensor | None = None) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError


def mlp(sizes: list[int], activation: type[nn.Module] = nn.Tanh) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


def current_velocity(history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Body-frame ``(vx, vy, yaw_rate)`` at the current step, each ``[B]`` (m/s, m/s, rad/s)."""
    velocity = history[:, -1, cv.HISTORY_VELOCITY]
    return velocity[:, 0], velocity[:, 1], velocity[:, 2]


def delta_from_motion(dx: torch.Tensor, dy: torch.Tensor, dyaw: torch.Tensor, vx1: torch.Tensor,
                      vy1: torch.Tensor, w1: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
    """Assemble ``[B, 6]`` DELTA from a displacement in the body frame at t and the velocities at t+1."""
    vx0, vy0, w0 = current_velocity(history)
    return torch.stack([dx, dy, dyaw, vx1 - vx0, vy1 - vy0, w1 - w0], dim=-1)
