"""Mid-corner ice: the PyBullet car's answer to grip lost in a steady turn, beside each dynamics model's.

At each speed the car drives straight for 2 s on asphalt, holds a steering step for 1 s (a steady turn), then
the ground under it turns to ice (μ 0.15) for 3 s while the command is held. Every model is rolled out open
loop from the turn's history under the same commands, its surface label switching to ice at the same step. The
table gives the largest sideslip velocity |vy| on the ice (a spinning car slides sideways at several m/s)
and how far the end point lies from the same run without ice (how far the ice carries the car off its line).
A model that slides less than the car teaches its policies that a turn on ice can be held.

    python scripts/ice_switch.py --registry /tmp/dev/registry dyn-ddm-re-c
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
from s2s.core.sim.surface import SurfaceMap

SPEEDS = (8.0, 13.0, 16.0)  # m/s
STEPS = (0.05, 0.1, 0.2)  # normalised steering commands
STRAIGHT_S, TURN_S, ICE_S = 2.0, 1.0, 3.0


def car_run(speed: float, step: float, ice: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``states [T+1, 6]`` (STATE), ``actions [T, 2]`` (ACTION) and the surface ``[T]`` under the car."""
    car = PyBulletCar()
    dt = car.rates.control_dt
    s = car.reset(speed=speed)
    states, actions, surface = [_row(s)], [], []
    for k in range(int(round((STRAIGHT_S + TURN_S + ICE_S) / dt))):
        on_ice = ice and k * dt >= STRAIGHT_S + TURN_S
        if on_ice and car.surface_map.base != cv.ICE:
            car.surface_map = SurfaceMap(base=cv.ICE)
        # The throttle holds the speed until the switch, then stays light (no driver reaction), in both runs:
        # the run without ice gets the same commands.
        held = k * dt < STRAIGHT_S + TURN_S
        tau = float(np.clip(0.3 * (speed - np.hypot(s.vx, s.vy)) + 0.1, -1.0, 1.0)) if held else 0.1
        s = car.step(tau, step if k * dt >= STRAIGHT_S else 0.0)
        states.append(_row(s))
        actions.append((tau, step if k * dt >= STRAIGHT_S else 0.0))
        surface.append(cv.ICE if on_ice else cv.ASPHALT)
    car.close()
    return np.asarray(states), np.asarray(actions), np.asarray(surface)


def _row(s) -> list[float]:  # noqa: ANN001
    return [s.x, s.y, s.yaw, s.vx, s.vy, s.yaw_rate]


@torch.no_grad()
def model_states(model: DynamicsModel, states: np.ndarray, actions: np.ndarray, surface: np.ndarray,
                 start: int) -> np.ndarray:
    """``[T + 1 - start, 6]`` STATE the model predicts from step ``start`` on under the logged actions and
    surface labels, its history the logged steps before ``start``."""
    rows = []
    for k in range(start - model.spec.horizon + 1, start + 1):
        delta = cv.body_delta(torch.as_tensor(states[k - 1]), torch.as_tensor(states[k]))
        rows.append(torch.cat([delta.float(), torch.as_tensor(states[k, cv.BODY_VELOCITY], dtype=torch.float32),
                               torch.as_tensor(actions[k - 1], dtype=torch.float32)]))
    history = torch.stack(rows)[None]
    state = torch.as_tensor(states[start], dtype=torch.float64)[None]
    out = [state[0].numpy().copy()]
    for k in range(start, len(actions)):
        action = torch.as_tensor(actions[k], dtype=torch.float32)[None]
        label = torch.tensor([int(surface[k])]) if model.conditional else None
        delta = model(history, action, label)
        state = cv.apply_body_delta(state, delta.double())
        out.append(state[0].numpy().copy())
        row = torch.cat([delta[0], state[0, cv.BODY_VELOCITY].float(), action[0]])
        history = torch.cat([history[:, 1:], row[None, None]], 1)
    return np.asarray(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("models", nargs="+", help="dynamics artifacts (refs)")
    parser.add_argument("--registry", default="registry")
    args = parser.parse_args()
    registry = Registry(args.registry)
    models = {ref: load_model(registry.get(ref, kind="dynamics").root) for ref in args.models}
    print("| speed (m/s) | δ | who | max \\|vy\\| on ice (m/s) | off its line after 3 s (m) |")
    print("|---|---|---|---|---|")
    for speed in SPEEDS:
        for step in STEPS:
            dry, dry_actions, dry_surface = car_run(speed, step, ice=False)
            wet, wet_actions, wet_surface = car_run(speed, step, ice=True)
            start = int(np.argmax(wet_surface == cv.ICE))
            slide = np.abs(wet[start:, cv.VY]).max()
            print(f"| {speed:.0f} | {step} | car | {slide:.2f} | "
                  f"{np.linalg.norm(wet[-1, cv.POSITION] - dry[-1, cv.POSITION]):.1f} |")
            for ref, model in models.items():
                on_ice = model_states(model, wet, wet_actions, wet_surface, start)
                on_asphalt = model_states(model, dry, dry_actions, dry_surface, start)
                off = np.linalg.norm(on_ice[-1, cv.POSITION] - on_asphalt[-1, cv.POSITION])
                print(f"| {speed:.0f} | {step} | {ref} | {np.abs(on_ice[:, cv.VY]).max():.2f} | {off:.1f} |")


if __name__ == "__main__":
    main()
