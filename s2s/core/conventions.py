"""Layouts, frames and units used everywhere in s2s (see ``docs/conventions.md``).

Frames
    *world*: x east, y north, z up, metres; yaw counter-clockwise from +x, radians, wrapped to [-π, π).
    *body*: origin at the vehicle's reference point, x forward, y left, z up.

Layouts (last axis of every array that carries them)
    state  ``[x, y, yaw, vx, vy, yaw_rate]``: pose in the world frame, velocities in the body frame
           (m, m, rad, m/s, m/s, rad/s).
    action ``[tau, delta]`` in [-1, 1]: tau > 0 throttle, tau < 0 brake; delta > 0 steers left.
    delta  ``[dx_b, dy_b, dyaw, dvx, dvy, dyaw_rate]``: the body-frame increment Δs^(b) from step t to t+1 —
           the displacement expressed in the body frame at t, the wrapped yaw change, and the change of the
           body-frame velocities. Every dynamics model predicts this, and the envs integrate it with
           :func:`apply_body_delta`.

The conversions accept numpy arrays, torch tensors (any device, any dtype) or floats, batched over every
leading axis, and return the same type. Use float64 for world positions that must stay exact far from the
origin; float32 keeps about 3e-5 m of resolution at 500 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Layout:
    """Names and units of the entries along the last axis of an array."""

    names: tuple[str, ...]
    units: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.units):
            raise ValueError(f"layout has {len(self.names)} names but {len(self.units)} units")

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def as_dict(self) -> dict[str, list[str]]:
        """JSON-ready form, stored inside artifacts so a reader needs no code to interpret the columns."""
        return {"names": list(self.names), "units": list(self.units)}


STATE = Layout(("x", "y", "yaw", "vx", "vy", "yaw_rate"), ("m", "m", "rad", "m/s", "m/s", "rad/s"))
ACTION = Layout(("tau", "delta"), ("1", "1"))
DELTA = Layout(
    ("dx_b", "dy_b", "dyaw", "dvx", "dvy", "dyaw_rate"), ("m", "m", "rad", "m/s", "m/s", "rad/s")
)

# The car is left–right symmetric: the mirror image of a motion (reflected in the body x axis) is as
# physical as the motion. These components change sign in the mirror image; every other one is unchanged.
MIRRORED = frozenset({"y", "yaw", "vy", "yaw_rate", "delta", "dy_b", "dyaw", "dvy", "dyaw_rate", "prev_delta"})


def mirror_signs(layout: Layout) -> np.ndarray:
    """``[len(layout)]`` of ±1: the factor that maps an array in ``layout`` onto its mirror image."""
    return np.array([-1.0 if name in MIRRORED else 1.0 for name in layout.names])


# Indices into STATE (and, position by position, into DELTA).
X, Y, YAW, VX, VY, YAW_RATE = range(6)
POSITION = slice(X, Y + 1)  # the world position (x, y) of a STATE
POSE = slice(X, YAW + 1)  # the world pose (x, y, yaw) of a STATE
BODY_VELOCITY = slice(VX, YAW_RATE + 1)  # the body-frame velocities (vx, vy, yaw_rate) of a STATE
# Indices into ACTION.
TAU, STEER = range(2)

# The history a dynamics model sees, one row per past step k = t-H+1 … t (last axis of `history`):
# the delta that arrived at k, the body-frame velocities at k, and the action that caused that delta.
HISTORY = Layout(
    ("dx_b", "dy_b", "dyaw", "dvx", "dvy", "dyaw_rate", "vx", "vy", "yaw_rate", "prev_tau", "prev_delta"),
    ("m", "m", "rad", "m/s", "m/s", "rad/s", "m/s", "m/s", "rad/s", "1", "1"),
)
# The body-frame velocities (vx, vy, yaw_rate) in a HISTORY row.
HISTORY_VELOCITY = slice(HISTORY.index("vx"), HISTORY.index("yaw_rate") + 1)

# A logged or reference trajectory point (scenes, tracks): world pose and speed along the heading.
REFERENCE = Layout(("x", "y", "yaw", "speed"), ("m", "m", "rad", "m/s"))
# A waypoint as the policy sees it: a REFERENCE point relative to the ego pose, in the ego body frame.
WAYPOINT = Layout(("dx", "dy", "dyaw", "dspeed"), ("m", "m", "rad", "m/s"))
# Indices into REFERENCE (and, position by position, into WAYPOINT).
REF_X, REF_Y, REF_YAW, REF_SPEED = range(4)
REF_POSITION = slice(REF_X, REF_Y + 1)

# Surface labels σ: the integer id is what models embed and what Parquet columns store.
SURFACES: tuple[str, ...] = ("asphalt", "ice")
ASPHALT, ICE = range(2)
# Peak tyre-road friction of each surface in the simulator (dimensionless). Ice is calibrated to the source
# simulator the paper used: BeamNG's ground models give ice 0.40 static / 0.20 sliding friction against
# asphalt's 0.98 / 0.70, i.e. 29-41 % of asphalt's grip; a cornering tyre on ice slides, so the sliding
# ratio is taken (docs/deploy.md, "The ice's grip").
ASPHALT_MU, ICE_MU = 1.0, 0.3

TWO_PI = 2.0 * math.pi


def surface_id(name: str) -> int:
    """Integer id of a surface label name (``"asphalt"`` → 0, ``"ice"`` → 1)."""
    try:
        return SURFACES.index(name)
    except ValueError:
        raise ValueError(f"unknown surface {name!r}; known: {', '.join(SURFACES)}") from None


def wrap_angle(angle: Any) -> Any:
    """Wrap radians to [-π, π). Shape and type preserved."""
    wrapped = (angle + math.pi) % TWO_PI - math.pi
    # Float rounding can land exactly on +π (e.g. for -1e-20); fold it to -π to keep the interval half-open.
    if isinstance(wrapped, float):
        return wrapped - TWO_PI if wrapped >= math.pi else wrapped
    return _where(wrapped >= math.pi, wrapped - TWO_PI, wrapped)


def rotate_world_to_body(vx_w: Any, vy_w: Any, yaw: Any) -> tuple[Any, Any]:
    """Express world-frame vector components (any unit) in a body frame with heading ``yaw`` (rad)."""
    s, c = _sin(yaw), _cos(yaw)
    return c * vx_w + s * vy_w, -s * vx_w + c * vy_w


def rotate_body_to_world(vx_b: Any, vy_b: Any, yaw: Any) -> tuple[Any, Any]:
    """Express body-frame vector components in the world frame; inverse of :func:`rotate_world_to_body`."""
    s, c = _sin(yaw), _cos(yaw)
    return c * vx_b - s * vy_b, s * vx_b + c * vy_b


def body_delta(state_t: Any, state_t1: Any) -> Any:
    """Body-frame delta Δs^(b) taking ``state_t`` to ``state_t1``.

    Args: two states ``[..., 6]`` (STATE layout, world pose, body velocities).
    Returns: ``[..., 6]`` in DELTA layout, displacement in the body frame at t.
    """
    dx_b, dy_b = rotate_world_to_body(
        state_t1[..., X] - state_t[..., X], state_t1[..., Y] - state_t[..., Y], state_t[..., YAW]
    )
    dyaw = wrap_angle(state_t1[..., YAW] - state_t[..., YAW])
    dvel = [state_t1[..., i] - state_t[..., i] for i in (VX, VY, YAW_RATE)]
    return _stack([dx_b, dy_b, dyaw, *dvel], like=state_t)


def apply_body_delta(state_t: Any, delta: Any) -> Any:
    """Integrate one body-frame delta: the inverse of :func:`body_delta`.

    Args: ``state_t [..., 6]`` (STATE layout), ``delta [..., 6]`` (DELTA layout, body frame at t).
    Returns: ``state_t1 [..., 6]`` with yaw wrapped to [-π, π).
    """
    dx_w, dy_w = rotate_body_to_world(delta[..., X], delta[..., Y], state_t[..., YAW])
    columns = [
        state_t[..., X] + dx_w,
        state_t[..., Y] + dy_w,
        wrap_angle(state_t[..., YAW] + delta[..., YAW]),
        *[state_t[..., i] + delta[..., i] for i in (VX, VY, YAW_RATE)],
    ]
    return _stack(columns, like=state_t)


def push_history(history: Any, delta: Any, velocity: Any, action: Any) -> Any:
    """The history one step later: ``history [..., H, 11]`` (HISTORY, oldest row first) without its oldest row,
    and the step just taken appended — the ``delta [..., 6]`` (DELTA, body frame) that arrived, the body-frame
    ``velocity [..., 3]`` after it (m/s, m/s, rad/s) and the ``action [..., 2]`` (ACTION) that caused it."""
    row = _concatenate([delta, velocity, action], like=history)
    return _concatenate([history[..., 1:, :], row[..., None, :]], like=history, axis=-2)


def trajectory_to_deltas(states: Any) -> Any:
    """Deltas between consecutive states: ``[..., T, 6]`` states → ``[..., T-1, 6]`` deltas."""
    return body_delta(states[..., :-1, :], states[..., 1:, :])


def integrate_deltas(state_0: Any, deltas: Any) -> Any:
    """Roll a start state forward through deltas: ``[..., 6]`` and ``[..., T, 6]`` → states ``[..., T+1, 6]``."""
    states = [state_0]
    for t in range(deltas.shape[-2]):
        states.append(apply_body_delta(states[-1], deltas[..., t, :]))
    return _stack(states, like=state_0, axis=-2)


# --- numpy / torch dispatch -------------------------------------------------------------------------
# Written once for both libraries: numpy arrays and floats take numpy's functions, tensors their methods.


def _is_numpy(x: Any) -> bool:
    return isinstance(x, (np.ndarray, np.generic, float, int))


def _sin(x: Any) -> Any:
    return np.sin(x) if _is_numpy(x) else x.sin()


def _cos(x: Any) -> Any:
    return np.cos(x) if _is_numpy(x) else x.cos()


def _where(cond: Any, a: Any, b: Any) -> Any:
    if _is_numpy(a):
        return np.where(cond, a, b)
    import torch

    return torch.where(cond, a, b)


def _stack(columns: list[Any], *, like: Any, axis: int = -1) -> Any:
    if _is_numpy(like):
        return np.stack(columns, axis=axis)
    import torch

    return torch.stack(columns, dim=axis)


def _concatenate(parts: list[Any], *, like: Any, axis: int = -1) -> Any:
    if _is_numpy(like):
        return np.concatenate(parts, axis=axis)
    import torch

    return torch.cat(parts, dim=axis)
