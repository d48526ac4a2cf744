"""Frames and layouts: the body-frame delta must round-trip exactly through integration."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from s2s.core import conventions as cv

finite = dict(allow_nan=False, allow_infinity=False)


def random_trajectory(seed: int, steps: int = 101) -> np.ndarray:
    """A plausible driven path: speeds 0–40 m/s, yaw rates up to ±1 rad/s, 10 Hz, world pose up to km."""
    rng = np.random.default_rng(seed)
    states = np.zeros((steps, 6))
    states[0, :3] = rng.uniform(-2000, 2000), rng.uniform(-2000, 2000), rng.uniform(-math.pi, math.pi)
    vel = rng.uniform([-2, -3, -1], [40, 3, 1], size=(steps, 3))
    for t in range(1, steps):
        yaw = states[t - 1, 2]
        speed_w = cv.rotate_body_to_world(vel[t - 1, 0], vel[t - 1, 1], yaw)
        states[t, 0] = states[t - 1, 0] + 0.1 * speed_w[0]
        states[t, 1] = states[t - 1, 1] + 0.1 * speed_w[1]
        states[t, 2] = cv.wrap_angle(yaw + 0.1 * vel[t - 1, 2])
    states[:, 3:] = vel
    return states


def assert_states_close(a, b) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert np.max(np.abs(a[..., :2] - b[..., :2])) < 1e-6, "position drifted more than 1e-6 m"
    assert np.max(np.abs(cv.wrap_angle(a[..., 2] - b[..., 2]))) < 1e-6, "yaw drifted more than 1e-6 rad"
    assert np.max(np.abs(a[..., 3:] - b[..., 3:])) < 1e-6


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_integrating_deltas_reproduces_a_100_step_trajectory_numpy(seed: int) -> None:
    states = random_trajectory(seed)
    deltas = cv.trajectory_to_deltas(states)
    assert deltas.shape == (100, 6)
    assert_states_close(cv.integrate_deltas(states[0], deltas), states)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_integrating_deltas_reproduces_a_100_step_trajectory_torch(seed: int) -> None:
    states = torch.from_numpy(random_trajectory(seed))
    deltas = cv.trajectory_to_deltas(states)
    rebuilt = cv.integrate_deltas(states[0], deltas)
    assert isinstance(rebuilt, torch.Tensor) and rebuilt.dtype == torch.float64
    assert_states_close(rebuilt.numpy(), states.numpy())


def test_torch_and_numpy_agree_and_batch_over_leading_axes() -> None:
    batch = np.stack([random_trajectory(s, steps=8) for s in range(5)])  # [5, 8, 6]
    np_deltas = cv.trajectory_to_deltas(batch)
    torch_deltas = cv.trajectory_to_deltas(torch.from_numpy(batch))
    assert np_deltas.shape == (5, 7, 6)
    np.testing.assert_allclose(torch_deltas.numpy(), np_deltas, atol=1e-12)


@given(st.floats(-1e6, 1e6, **finite))
def test_wrap_angle_lands_in_half_open_interval(angle: float) -> None:
    for value in (cv.wrap_angle(angle), float(cv.wrap_angle(np.array(angle))),
                  float(cv.wrap_angle(torch.tensor(angle, dtype=torch.float64)))):
        assert -math.pi <= value < math.pi
        assert math.isclose(math.sin(value), math.sin(angle), abs_tol=1e-6)
        assert math.isclose(math.cos(value), math.cos(angle), abs_tol=1e-6)


def test_wrap_angle_folds_plus_pi_to_minus_pi() -> None:
    assert cv.wrap_angle(math.pi) == -math.pi
    assert cv.wrap_angle(-1e-20) < math.pi


def test_body_delta_of_forward_driving_is_along_body_x() -> None:
    # Heading north (yaw = π/2) and moving 2 m north: 2 m forward, nothing sideways, in the body frame.
    s0 = np.array([10.0, 5.0, math.pi / 2, 20.0, 0.0, 0.0])
    s1 = np.array([10.0, 7.0, math.pi / 2, 21.0, 0.5, 0.1])
    delta = cv.body_delta(s0, s1)
    np.testing.assert_allclose(delta, [2.0, 0.0, 0.0, 1.0, 0.5, 0.1], atol=1e-12)


def test_left_is_positive_body_y() -> None:
    s0 = np.array([0.0, 0.0, 0.0, 0, 0, 0])
    s1 = np.array([0.0, 1.0, 0.0, 0, 0, 0])  # heading east, moved north: to the car's left
    assert cv.body_delta(s0, s1)[cv.Y] == pytest.approx(1.0)


@given(st.floats(-100, 100, **finite), st.floats(-100, 100, **finite), st.floats(-10, 10, **finite))
def test_rotations_are_inverse(vx: float, vy: float, yaw: float) -> None:
    back = cv.rotate_body_to_world(*cv.rotate_world_to_body(vx, vy, yaw), yaw)
    assert back[0] == pytest.approx(vx, abs=1e-9) and back[1] == pytest.approx(vy, abs=1e-9)


def test_layouts_describe_the_documented_columns() -> None:
    assert cv.STATE.names == ("x", "y", "yaw", "vx", "vy", "yaw_rate")
    assert cv.ACTION.names == ("tau", "delta")
    assert len(cv.DELTA) == 6 and cv.DELTA.units[cv.YAW] == "rad"
    assert cv.surface_id("ice") == cv.ICE
    with pytest.raises(ValueError, match="unknown surface 'snow'"):
        cv.surface_id("snow")
