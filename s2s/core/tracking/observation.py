"""The policy's observation, built the same way in the learned env and in the high-fidelity simulator.

Two tensors, both in SI units (the policy normalises them itself, so its bundle carries the statistics):
    ego        ``[N, E]``: ``[vx, vy, yaw_rate, length, width]`` (``kind="full"``) or
               ``[speed, length, width]`` (``kind="speed"``), then the previous command ``[last_tau,
               last_delta]`` (conventions.ACTION) with ``last_action``, then ``surface`` (0 asphalt, 1 ice)
               with the oracle label
    waypoints  ``[N, K, 4]``: the next K reference points in the ego body frame (conventions.WAYPOINT)

Why the previous command: the car's steering is rate-limited (its road-wheel angle lags the command), the
learned dynamics see past commands in their history, and the reward charges the change of command — so
without it the policy acts on a state it cannot see, and at speed it steers in oscillation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from s2s.core import conventions as cv

OBSERVATIONS = ("full", "speed")
LAST_ACTION = cv.Layout(tuple(f"last_{name}" for name in cv.ACTION.names), cv.ACTION.units)  # the previous command


@dataclass(frozen=True)
class ObservationSpec:
    """Which observation a policy gets."""

    kind: str = "full"
    waypoints: int = 10
    oracle_label: bool = False
    last_action: bool = True

    def __post_init__(self) -> None:
        if self.kind not in OBSERVATIONS:
            raise ValueError(f"observation kind {self.kind!r}: use one of {', '.join(OBSERVATIONS)}")
        if self.waypoints < 1:
            raise ValueError(f"observation waypoints = {self.waypoints}: need at least 1")

    @property
    def ego_layout(self) -> cv.Layout:
        names, units = (("vx", "vy", "yaw_rate"), ("m/s", "m/s", "rad/s")) if self.kind == "full" else \
            (("speed",), ("m/s",))
        names, units = names + ("length", "width"), units + ("m", "m")
        if self.last_action:
            names, units = names + LAST_ACTION.names, units + LAST_ACTION.units
        if self.oracle_label:
            names, units = names + ("surface",), units + ("1",)
        return cv.Layout(names, units)

    @property
    def ego_dim(self) -> int:
        return len(self.ego_layout)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "waypoints": self.waypoints, "oracle_label": self.oracle_label,
                "last_action": self.last_action, "ego": self.ego_layout.as_dict(), "waypoint": cv.WAYPOINT.as_dict()}

    @classmethod
    def from_dict(cls, data: dict) -> ObservationSpec:
        """The spec :meth:`to_dict` wrote; a stored ego layout must be the one the spec builds. Bundles
        written before ``last_action`` existed have none."""
        spec = cls(data["kind"], int(data["waypoints"]), bool(data["oracle_label"]),
                   bool(data.get("last_action", False)))
        if "ego" in data and data["ego"] != spec.ego_layout.as_dict():
            raise ValueError(f"ego layout {data['ego']} is not the one its observation spec builds")
        return spec



def ego_features(spec: ObservationSpec, velocity: torch.Tensor, size: torch.Tensor,
                 surface: torch.Tensor | None = None, last_action: torch.Tensor | None = None) -> torch.Tensor:
    """``[N, E]`` from body velocities ``[N, 3]`` (vx, vy, yaw_rate; m/s, m/s, rad/s), vehicle
    ``size [N, 2]`` (length, width; m), the previous command ``last_action [N, 2]`` (conventions.ACTION,
    normalised) when the spec takes it and, for the oracle, the surface label ``[N]`` (0/1)."""
    speed = torch.linalg.vector_norm(velocity[:, :2], dim=-1, keepdim=True)  # |(vx, vy)|
    motion = velocity if spec.kind == "full" else speed
    parts = [motion, size.to(velocity.dtype)]
    if spec.last_action:
        if last_action is None:
            raise ValueError("a last-action observation needs the previous command")
        parts.append(last_action.to(velocity.dtype))
    if spec.oracle_label:
        if surface is None:
            raise ValueError("an oracle-label observation needs the surface label")
        parts.append(surface.to(velocity.dtype)[:, None])
    return torch.cat(parts, dim=-1)


def waypoint_features(pose: torch.Tensor, speed: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Reference points ``[N, K, 4]`` (conventions.REFERENCE, world frame) seen from the ego.

    Args: ``pose [N, 3]`` (x, y, yaw; world, m, rad), ``speed [N]`` (m/s).
    Returns: ``[N, K, 4]`` conventions.WAYPOINT: offsets in the ego body frame, wrapped heading difference,
    speed difference (reference − ego).
    """
    dx_w = reference[..., cv.REF_X] - pose[:, None, cv.X]
    dy_w = reference[..., cv.REF_Y] - pose[:, None, cv.Y]
    dx, dy = cv.rotate_world_to_body(dx_w, dy_w, pose[:, None, cv.YAW])
    dyaw = cv.wrap_angle(reference[..., cv.REF_YAW] - pose[:, None, cv.YAW])
    return torch.stack([dx, dy, dyaw, reference[..., cv.REF_SPEED] - speed[:, None]], dim=-1)
