"""A policy's whole control step as one module: the car's state and the reference ahead in, the command out.

What a deployment runs every control period — build the observation (``tracking.observation``), normalise
it, run the network, take tanh of the Gaussian's mean, scale the steering by the bundle's envelope — in one
graph. ``s2s deploy`` runs it eagerly, and ``s2s export`` writes this same module to ONNX and TorchScript,
so an exported policy needs nothing of s2s to drive: a car's state and a reference path are enough.

Inputs, float32, batch first (:func:`inputs_of` lists those a policy takes, in order):

    state        [B, 6]     conventions.STATE: x, y, yaw (world frame; m, rad), vx, vy, yaw_rate (body frame,
                            x forward, y left; m/s, rad/s)
    size         [B, 2]     body length, width (m)
    last_action  [B, 2]     the command applied over the last control period (conventions.ACTION; zero at a
                            run's start) — policies that observe their previous command
    surface      [B]        0 asphalt, 1 ice under the car — oracle-label policies
    reference    [B, K, 4]  the next K reference points (conventions.REFERENCE, world frame), one control
                            period apart along the reference lap

Outputs: ``action [B, 2]`` (conventions.ACTION, in [-1, 1], envelope applied); with ``gaussian`` also
``loc [B, 2]`` and ``scale [B, 2]``, the pre-tanh Gaussian the policy samples from in training.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from s2s.core import conventions as cv
from s2s.core.policy.bundle import Policy
from s2s.core.tracking.actuation import SteeringEnvelope
from s2s.core.tracking.observation import LAST_ACTION, ObservationSpec, ego_features, waypoint_features

SIZE = cv.Layout(("length", "width"), ("m", "m"))
Runtime = Callable[[dict[str, np.ndarray]], np.ndarray]  # feeds {input name: float32 [B, …]} → action [B, 2]
SURFACE = cv.Layout(("surface",), ("1",))


@dataclass(frozen=True)
class Tensor:
    """One input or output of the step: its name, shape (``B`` the batch, ``K`` the waypoints), the layout
    of its last axis, its frame and what it is."""

    name: str
    shape: tuple[str | int, ...]
    layout: cv.Layout
    frame: str
    doc: str
    dtype: str = "float32"

    def to_dict(self, sizes: dict[str, int]) -> dict:
        """JSON-ready, with the named dimensions in ``sizes`` (``{"K": 10}``) filled in."""
        return {"name": self.name, "dtype": self.dtype, "shape": [sizes.get(d, d) for d in self.shape],
                "fields": self.layout.as_dict(), "frame": self.frame, "doc": self.doc}


STATE = Tensor("state", ("B", 6), cv.STATE, "x, y, yaw: world; vx, vy, yaw_rate: body (x forward, y left)",
               "The car now: world pose and body-frame velocities.")
CAR_SIZE = Tensor("size", ("B", 2), SIZE, "-", "The car's body length and width.")
LAST = Tensor("last_action", ("B", 2), LAST_ACTION, "-",
              "The command applied over the last control period (this model's previous action); zeros at start.")
LABEL = Tensor("surface", ("B",), SURFACE, "-", "The surface under the car: 0 asphalt, 1 ice (oracle label).")
REFERENCE = Tensor("reference", ("B", "K", 4), cv.REFERENCE, "world",
                   "The reference lap's next K points, one control period apart, from the car's projection.")
ACTION = Tensor("action", ("B", 2), cv.ACTION, "-",
                "The command to hold for one control period: throttle/brake tau and steering delta in [-1, 1].")
LOC = Tensor("loc", ("B", 2), cv.ACTION, "-", "Mean of the pre-tanh Gaussian (before the steering envelope).")
SCALE = Tensor("scale", ("B", 2), cv.ACTION, "-", "Standard deviation of the pre-tanh Gaussian.")


def inputs_of(spec: ObservationSpec) -> tuple[Tensor, ...]:
    """The step's inputs for a policy with observation ``spec``, in the order :class:`PolicyStep` takes them."""
    return (STATE, CAR_SIZE, *((LAST,) if spec.last_action else ()), *((LABEL,) if spec.oracle_label else ()),
            REFERENCE)


def outputs_of(gaussian: bool) -> tuple[Tensor, ...]:
    return (ACTION, LOC, SCALE) if gaussian else (ACTION,)


class PolicyStep(nn.Module):
    """``forward(*inputs)`` (:func:`inputs_of`, in order) → ``action`` (and ``loc, scale`` with ``gaussian``)."""

    def __init__(self, policy: Policy, gaussian: bool = False):
        super().__init__()
        self.net, self.observation, self.gaussian = policy.net, policy.observation, gaussian
        self.envelope = SteeringEnvelope.from_bundle(policy.info)
        self.inputs = tuple(t.name for t in inputs_of(policy.observation))
        self.outputs = tuple(t.name for t in outputs_of(gaussian))

    def forward(self, *tensors: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, ...]:
        given = dict(zip(self.inputs, tensors))
        state = given[STATE.name]
        velocity, pose = state[:, cv.BODY_VELOCITY], state[:, cv.POSE]
        speed = torch.linalg.vector_norm(velocity[:, :2], dim=-1)  # |(vx, vy)|, m/s
        ego = ego_features(self.observation, velocity, given[CAR_SIZE.name], given.get(LABEL.name),
                           given.get(LAST.name))
        waypoints = waypoint_features(pose, speed, given[REFERENCE.name])
        if not self.gaussian:
            return self.envelope.command(self.net.act(ego, waypoints), speed)
        loc, scale, _ = self.net(ego, waypoints)
        return self.envelope.command(torch.tanh(loc), speed), loc, scale

    def example(self, batch: int = 2) -> tuple[torch.Tensor, ...]:
        """Plausible inputs (a car at 20 m/s on a straight reference) for tracing and export."""
        k = self.observation.waypoints
        ahead = torch.arange(1, k + 1, dtype=torch.float32) * 2.0
        made = {STATE.name: torch.tensor([[0.0, 0.0, 0.0, 20.0, 0.0, 0.0]]),
                CAR_SIZE.name: torch.tensor([[4.7, 1.8]]), LAST.name: torch.zeros(1, 2), LABEL.name: torch.zeros(1),
                REFERENCE.name: torch.stack([ahead, torch.zeros(k), torch.zeros(k), torch.full((k,), 20.0)], -1)[None]}
        return tuple(made[name].expand(batch, *made[name].shape[1:]).contiguous() for name in self.inputs)


def step_inputs(step: PolicyStep, state: np.ndarray, size: np.ndarray, reference: np.ndarray,
                last_action: np.ndarray | None = None, surface: float = 0.0) -> dict[str, np.ndarray]:
    """One car's inputs ``{name: float32 array with a batch of 1}`` from ``state [6]`` (conventions.STATE),
    ``size [2]`` (m), ``reference [K, 4]`` (conventions.REFERENCE, world), the previous command ``[2]`` and
    the surface id under the car (those the policy takes)."""
    given = {STATE.name: state, CAR_SIZE.name: size, LAST.name: last_action, LABEL.name: surface,
             REFERENCE.name: reference}
    return {name: np.asarray(given[name], dtype=np.float32)[None] for name in step.inputs}


class Eager:
    """A step run by torch: ``feeds {name: [B, …]}`` → its first output (numpy); ``step`` is a module with
    ``inputs`` (its argument names, in order): a :class:`PolicyStep`, or an exported dynamics model's."""

    def __init__(self, step: nn.Module, device: str | torch.device = "cpu"):
        self.step, self.device = step, torch.device(device)

    @torch.no_grad()
    def __call__(self, feeds: dict[str, np.ndarray]) -> np.ndarray:
        out = self.step(*(torch.from_numpy(feeds[name]).to(self.device) for name in self.step.inputs))
        return (out[0] if isinstance(out, tuple) else out).cpu().numpy()
