"""The high-fidelity vehicle simulator (the only package that imports pybullet).

:class:`Simulator` is the interface; :class:`PyBulletCar` implements it with a full-size sprung car whose
tyre forces come from a slip-based model on a per-wheel surface map.
"""

from s2s.core.sim.interface import Rates, Simulator, VehicleState, WheelState
from s2s.core.sim.surface import Patch, SurfaceMap, SurfaceTypes
from s2s.core.sim.tyre import SurfaceType
from s2s.core.sim.vehicle import VehicleParams, top_speed_mps

__all__ = ["Patch", "PyBulletCar", "Rates", "Simulator", "SurfaceMap", "SurfaceType", "SurfaceTypes",
           "VehicleParams", "VehicleState", "WheelState", "top_speed_mps"]


def __getattr__(name: str):
    # PyBullet is imported only when the car itself is asked for.
    if name == "PyBulletCar":
        from s2s.core.sim.pybullet_car import PyBulletCar

        return PyBulletCar
    raise AttributeError(name)
