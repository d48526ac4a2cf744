"""Step-steer test: the PyBullet car's yaw-rate answer to a held steering step, beside each dynamics model's.

At each speed the car drives straight for 2 s (a throttle that holds the speed), then holds a steering step
for 3 s; every model is rolled out open loop from the straight part's history under the same commands. The
table gives the yaw rate 0.3 s and 2 s after the step (car, then model / car) and the time the yaw rate takes
to reach 63 % of its value at 2 s. A model that answers slower or weaker than the car teaches its policies to
steer harder and earlier than the car needs.

    python scripts/step_steer.py --registry /tmp/dev/registry dyn-bicycle dyn-ddm
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from s2s.core import conventions as cv
from s2s.core.dynamics.base import DynamicsModel
from s2s.core.dynamics.models import load_model
from s2s.core.registry import Registry
from s2s.core.sim.pybullet_car import PyBulletCar

SPEEDS = (10.0, 20.0, 30.0)  # m/s
STEPS = (0.05, 0.15)  # normalised steering commands
STRAIGHT_S, HELD_S = 2.0, 3.0
EARLY_S, LATE_S = 0.3, 2.0


def car_run(car: PyBulletCar, speed: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """``states [T+1, 6]`` (STATE) and ``actions [T, 2]`` (ACTION) of one step-steer run."""
    dt = car.rates.control_dt
    s = car.reset(speed=speed)
    states, actions = [_row(s)], []
    for k in range(int(round((STRAIGHT_S + HELD_S) / dt))):
        tau = float(np.clip(0.3 * (speed - np.hypot(s.vx, s.vy)) + 0.1, -1.0, 1.0))
        delta = step if k * dt >= STRAIGHT_S else 0.0
        s = car.step(tau, delta)
        states.append(_row(s))
        actions.append((tau, delta))
    return np.asarray(states), np.asarray(actions)


def _row(s) -> list[float]:  # noqa: ANN001
    return [s.x, s.y, s.yaw, s.vx, s.vy, s.yaw_rate]


@torch.no_grad()
def model_yaw_rates(model: DynamicsModel, states: np.ndarray, actions: np.ndarray, start: int) -> np.ndarray:
    """``[T - start]`` yaw rates (rad/s) the model predicts from step ``start`` on, under the logged
    actions, its history the logged steps before ``start``."""
    h = model.spec.horizon
    rows = []
    for k in range(start - h + 1, start + 1):
        delta = cv.body_delta(torch.as_tensor(states[k - 1]), torch.as_tensor(states[k]))
        rows.append(torch.cat([delta.float(), torch.as_tensor(states[k, cv.VX:], dtype=torch.float32),
                               torch.as_tensor(actions[k - 1], dtype=torch.float32)]))
    history = torch.stack(rows)[None]
    state = torch.as_tensor(states[start], dtype=torch.float64)[None]
    surface = torch.tensor([cv.ASPHALT])
    out = []
    for k in range(start, len(actions)):
        action = torch.as_tensor(actions[k], dtype=torch.float32)[None]
        delta = model(history, action, surface if model.conditional else None)
        state = cv.apply_body_delta(state, delta.double())
        out.append(float(state[0, cv.YAW_RATE]))
        row = torch.cat([delta[0], state[0, cv.VX:].float(), action[0]])
        history = torch.cat([history[:, 1:], row[None, None]], 1)
    return np.asarray(out)


def summary(yaw_rate: np.ndarray, dt: float) -> tuple[float, float, float]:
    """Yaw rate EARLY_S and LATE_S after the step, and the time (s) to 63 % of the late value."""
    early, late = yaw_rate[int(round(EARLY_S / dt)) - 1], yaw_rate[int(round(LATE_S / dt)) - 1]
    rise = np.argmax(np.abs(yaw_rate) >= 0.63 * abs(late)) + 1
    return float(early), float(late), float(rise * dt)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("models", nargs="+", help="dynamics artifacts (refs)")
    parser.add_argument("--registry", default="registry")
    args = parser.parse_args()
    registry = Registry(args.registry)
    models = {ref: load_model(registry.get(ref, kind="dynamics").root) for ref in args.models}
    car = PyBulletCar()
    dt = car.rates.control_dt
    start = int(round(STRAIGHT_S / dt))
    print("| speed (m/s) | δ | who | ω at 0.3 s (rad/s, or × car) | ω at 2 s | 63 % time (s) |")
    print("|---|---|---|---|---|---|")
    for speed in SPEEDS:
        for step in STEPS:
            states, actions = car_run(car, speed, step)
            early, late, rise = summary(states[start + 1:, cv.YAW_RATE], dt)
            print(f"| {speed:.0f} | {step} | car | {early:.3f} | {late:.3f} | {rise:.1f} |")
            for ref, model in models.items():
                m_early, m_late, m_rise = summary(model_yaw_rates(model, states, actions, start), dt)
                ratios = f"{m_early / early:.2f}× | {m_late / late:.2f}×"
                print(f"| {speed:.0f} | {step} | {ref} | {ratios} | {m_rise:.1f} |")
    car.close()


if __name__ == "__main__":
    main()
