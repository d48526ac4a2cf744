"""The learned car: a dynamics model stepping one car through the deployment loop (``s2s deploy --sim learned``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from s2s.core import conventions as cv
from s2s.core.errors import ConfigError
from s2s.core.sim import Patch, Rates, SurfaceMap, VehicleParams
from s2s.core.transfer.learned_car import LearnedCar
from tests.helpers.models import Kinematic


def _car(surface: SurfaceMap = SurfaceMap()) -> LearnedCar:
    return LearnedCar(Kinematic(), VehicleParams(), surface, Rates())


def test_a_car_reset_at_speed_rolls_on_straight_at_that_speed() -> None:
    car = _car()
    start = car.reset(5.0, -2.0, math.pi / 2, 10.0)  # heading north
    assert (start.x, start.y, start.speed, start.t) == (5.0, -2.0, 10.0, 0.0)
    for _ in range(10):
        state = car.step(0.0, 0.0)
    assert state.x == pytest.approx(5.0, abs=1e-5) and state.y == pytest.approx(8.0, rel=1e-5)
    assert state.speed == pytest.approx(10.0) and state.t == pytest.approx(1.0)
    assert car.substeps == [state]


def test_the_model_sees_the_history_and_the_command_as_in_the_learned_env() -> None:
    seen = {}

    class Recording(Kinematic):
        def forward(self, history, action, surface=None):
            seen.update(history=history.clone(), action=action.clone())
            return super().forward(history, action, surface)

    car = LearnedCar(Recording(), VehicleParams(), SurfaceMap(), Rates())
    car.reset(0.0, 0.0, 0.0, 8.0)
    car.step(0.5, -0.25)
    car.step(0.0, 0.0)
    history = seen["history"][0]  # [H, 11], oldest first
    assert history.shape == (Kinematic().spec.horizon, len(cv.HISTORY))
    last = history[-1]
    assert last[cv.HISTORY.index("prev_tau")] == 0.5 and last[cv.HISTORY.index("prev_delta")] == -0.25
    assert last[cv.HISTORY.index("vx")] == pytest.approx(8.0 + 4.0 * 0.5 * 0.1, rel=1e-5)
    assert torch.equal(history[0], torch.tensor([0.8, 0, 0, 0, 0, 0, 8.0, 0, 0, 0, 0]))  # straight at 8 m/s


def test_a_conditional_model_is_told_the_surface_under_the_car() -> None:
    ice = SurfaceMap([Patch.span(np.array([[0.0, 0.0], [1000.0, 0.0]]), 0.0, 1000.0, -50.0, 50.0)])
    turned = {}
    for name, surface in (("asphalt", SurfaceMap()), ("ice", ice)):
        car = _car(surface)
        car.reset(0.0, 0.0, 0.0, 10.0)
        for _ in range(5):
            state = car.step(0.0, 0.4)
        turned[name] = state.yaw
        assert state.surface == (cv.ICE if name == "ice" else cv.ASPHALT)
    assert turned["ice"] == pytest.approx(turned["asphalt"] / 2, rel=1e-4)  # the Kinematic model's ice


def test_a_model_of_another_control_period_is_refused() -> None:
    with pytest.raises(ConfigError, match="control"):
        LearnedCar(Kinematic(), VehicleParams(), SurfaceMap(), Rates(physics_hz=200, control_hz=20))


def test_a_non_finite_prediction_holds_the_car_where_it_was_and_is_a_fault() -> None:
    car = LearnedCar(Kinematic(nan_rows=[0]), VehicleParams(), SurfaceMap(), Rates())
    car.reset(1.0, 2.0, 0.0, 10.0)
    assert not car.faulted
    state = car.step(1.0, 0.0)
    assert (state.x, state.y, state.speed) == (1.0, 2.0, 10.0) and car.faulted
    car.reset(1.0, 2.0, 0.0, 10.0)
    assert not car.faulted


def test_a_run_whose_model_races_off_beyond_the_envs_limits_ends_as_a_fault() -> None:
    from s2s.core.dynamics.base import MAX_SPEED_MPS
    from s2s.core.track.speed import SpeedProfileConfig, speed_profile
    from s2s.core.transfer.expert import ExpertConfig, ExpertController
    from s2s.core.transfer.lap import LapLimits, Start, run_lap
    from s2s.core.transfer.reference import PROJECTION, LapReference
    from tests.test_track import oval

    class Rocket(Kinematic):  # full throttle gains 40 m/s a step
        def forward(self, history, action, surface=None):
            return super().forward(history, action * torch.tensor([100.0, 1.0]), surface)

    track = oval()
    reference = LapReference(track, speed_profile(track, SpeedProfileConfig()))
    car = LearnedCar(Rocket(), VehicleParams(), SurfaceMap(), Rates())
    expert = ExpertController(reference, VehicleParams(), 0.1, ExpertConfig())
    result = run_lap(car, expert, reference, Start(0.0, 0.0, 0.0, 5.0), LapLimits(), PROJECTION)
    assert result.outcome == "fault" and max(result.trace["speed"]) <= MAX_SPEED_MPS


def test_the_learned_car_steps_as_the_learned_env_steps_a_car_from_the_same_history() -> None:
    from tests.test_env import make_env, scene, straight_log

    class HistoryAware(Kinematic):  # its step depends on every row of the history, not only the last
        def forward(self, history, action, surface=None):
            delta = super().forward(history, action, surface)
            delta[:, 0] += 1e-3 * history[:, :, cv.HISTORY.index("dx_b")].sum(1)
            delta[:, 5] += 1e-2 * history[:, :, cv.HISTORY.index("prev_delta")].sum(1)
            return delta

    model = HistoryAware()
    env = make_env([scene([straight_log(speed=10.0)], [True])], model=model, steering_g=0.0)
    td = env.reset()
    x, y, yaw, vx, _, _ = env.state[0].tolist()
    car = LearnedCar(model, VehicleParams(), SurfaceMap(), Rates())
    car.reset(x, y, yaw, vx)  # the env's car starts on its straight log: the same history
    for command in [(0.3, 0.1), (0.0, -0.2), (-0.5, 0.05), (1.0, 0.4), (0.2, -0.3)] * 3:
        td["action"] = torch.tensor([command])
        _, td = env.step_and_maybe_reset(td)
        state = car.step(*command)
        assert state.state() == pytest.approx(env.state[0].double().numpy(), abs=1e-4)
