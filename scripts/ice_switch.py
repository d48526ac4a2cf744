"""Mid-corner ice: the PyBullet car's answer to grip lost in a steady turn, beside each dynamics model's.

At each speed the car drives straight for 2 s on asphalt, holds a steering step for 1 s (a steady turn), then
the ground under it turns to ice (the car's, μ 0.3 by default) for 3 s while the command is held. Every model
is rolled out open loop from the turn's history under the same commands, its surface label switching to ice
at the same step. The table gives the largest sideslip velocity |vy| on the ice (a spinning car slides
sideways at several m/s) and how far the end point lies from the same run without ice (how far the ice
carries the car off its line), and the largest sideslip of the same run without ice. A model that slides
less than the car teaches its policies that a turn on ice can be held; one that slides more, that the
slightest steering on ice spins the car. A residual model's base is rolled out alone too (``REF base``;
it takes no surface label, so its runs with and without ice are the same and it stays 0 m off its line): a
base that spins without ice is no model of the car by itself (docs/distill.md, ``--base``).

    python scripts/ice_switch.py --registry /tmp/dev/registry dyn-ddm-re-c
"""

from __future__ import annotations

import numpy as np

from s2s.core import conventions as cv
from s2s.core.dynamics.base import DynamicsModel
from s2s.core.dynamics.transformer import ResidualDynamics
from s2s.core.sim.pybullet_car import PyBulletCar
from s2s.core.sim.surface import SurfaceMap

from probes import model_states, models_from_args  # scripts/probes.py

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


def main() -> None:
    models = with_bases(models_from_args(__doc__))
    print("| speed (m/s) | δ | who | max \\|vy\\| on ice (m/s) | off its line after 3 s (m) "
          "| max \\|vy\\| without ice (m/s) |")
    print("|---|---|---|---|---|---|")
    for speed in SPEEDS:
        for step in STEPS:
            dry, dry_actions, dry_surface = car_run(speed, step, ice=False)
            wet, wet_actions, wet_surface = car_run(speed, step, ice=True)
            start = int(np.argmax(wet_surface == cv.ICE))
            print(f"| {speed:.0f} | {step} | car | {np.abs(wet[start:, cv.VY]).max():.2f} | "
                  f"{np.linalg.norm(wet[-1, cv.POSITION] - dry[-1, cv.POSITION]):.1f} | "
                  f"{np.abs(dry[start:, cv.VY]).max():.2f} |")
            for ref, model in models.items():
                on_ice = model_states(model, wet, wet_actions, start, wet_surface)
                on_asphalt = model_states(model, dry, dry_actions, start, dry_surface)
                off = np.linalg.norm(on_ice[-1, cv.POSITION] - on_asphalt[-1, cv.POSITION])
                print(f"| {speed:.0f} | {step} | {ref} | {np.abs(on_ice[:, cv.VY]).max():.2f} | {off:.1f} | "
                      f"{np.abs(on_asphalt[:, cv.VY]).max():.2f} |")


def with_bases(models: dict[str, DynamicsModel]) -> dict[str, DynamicsModel]:
    """``models``, each residual model followed by its base alone (``REF base``)."""
    out: dict[str, DynamicsModel] = {}
    for ref, model in models.items():
        out[ref] = model
        if isinstance(model, ResidualDynamics):
            out[f"{ref} base"] = model.base
    return out


if __name__ == "__main__":
    main()
