"""Step-steer test: the PyBullet car's yaw-rate answer to a held steering step, beside each dynamics model's.

At each speed the car drives straight for 2 s (a throttle that holds the speed), then holds a steering step
for 3 s; every model is rolled out open loop from the straight part's history under the same commands. The
table gives the yaw rate 0.3 s and 2 s after the step (car, then model / car) and the time the yaw rate takes
to reach 63 % of its value at 2 s. A model that answers slower or weaker than the car teaches its policies to
steer harder and earlier than the car needs.

    python scripts/step_steer.py --registry /tmp/dev/registry dyn-bicycle dyn-ddm
"""

from __future__ import annotations

import numpy as np

from s2s.core import conventions as cv
from s2s.core.sim.pybullet_car import PyBulletCar

from probes import model_states, models_from_args  # scripts/probes.py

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


def summary(yaw_rate: np.ndarray, dt: float) -> tuple[float, float, float]:
    """Yaw rate EARLY_S and LATE_S after the step, and the time (s) to 63 % of the late value."""
    early, late = yaw_rate[int(round(EARLY_S / dt)) - 1], yaw_rate[int(round(LATE_S / dt)) - 1]
    rise = np.argmax(np.abs(yaw_rate) >= 0.63 * abs(late)) + 1
    return float(early), float(late), float(rise * dt)


def main() -> None:
    models = models_from_args(__doc__)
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
                yaw_rate = model_states(model, states, actions, start)[1:, cv.YAW_RATE]
                m_early, m_late, m_rise = summary(yaw_rate, dt)
                ratios = f"{m_early / early:.2f}× | {m_late / late:.2f}×"
                print(f"| {speed:.0f} | {step} | {ref} | {ratios} | {m_rise:.1f} |")
    car.close()


if __name__ == "__main__":
    main()
