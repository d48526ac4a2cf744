"""Physical validation of the PyBullet car: does it brake, corner, slide and accelerate like a sedan?"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from s2s.core import conventions as cv
from s2s.core.errors import ConfigError
from s2s.core.sim import Patch, PyBulletCar, Rates, SurfaceMap, VehicleParams, top_speed_mps
from s2s.core.sim.vehicle import G, ackermann_angles
from tests.conftest import REPO

EVERYWHERE = np.array([[-1e5, -1e5], [1e5, -1e5], [1e5, 1e5], [-1e5, 1e5]])
SURFACES = {"asphalt": SurfaceMap(), "ice": SurfaceMap([Patch(EVERYWHERE, cv.ICE)])}


def mu_of(name: str) -> float:
    smap = SURFACES[name]
    return smap.coefficients(smap.surface_at(0.0, 0.0)).mu


def horizontal_accel(car: PyBulletCar) -> float:
    """|a| of the CG in the ground plane, averaged over the last control period (m/s²)."""
    return math.hypot(np.mean([s.ax for s in car.substeps]), np.mean([s.ay for s in car.substeps]))


def drive_at(car: PyBulletCar, speed: float, delta: float, steps: int) -> None:
    for _ in range(steps):
        car.step(float(np.clip(0.5 * (speed - car.state.vx), -1, 1)), delta)


@pytest.mark.parametrize("surface", ["asphalt", "ice"])
def test_full_braking_from_20_mps_stops_within_10_percent_of_the_ideal_distance(surface: str) -> None:
    car = PyBulletCar(surface_map=SURFACES[surface])
    start = car.reset(speed=20.0)
    while car.state.vx > 0.01 and car.state.t < 30:
        car.step(-1.0, 0.0)
    ideal = 20.0**2 / (2 * mu_of(surface) * G)
    distance = car.state.x - start.x
    assert abs(distance - ideal) / ideal < 0.10, f"{surface}: stopped in {distance:.1f} m, ideal {ideal:.1f} m"
    assert abs(car.state.y) < 0.05 and abs(car.state.yaw) < 0.01, "braking straight must stay straight"


@pytest.mark.parametrize("surface, speed", [("asphalt", 20.0), ("ice", 8.0)])
def test_steady_cornering_saturates_near_mu_g(surface: str, speed: float) -> None:
    car = PyBulletCar(surface_map=SURFACES[surface])
    car.reset(speed=speed)
    peak = 0.0
    for delta in np.linspace(0.0, 0.8, 41):  # a slow steering ramp at held speed
        drive_at(car, speed, float(delta), 5)
        peak = max(peak, horizontal_accel(car))
    mu_g = mu_of(surface) * G
    assert 0.85 * mu_g < peak < 1.08 * mu_g, f"{surface}: peak {peak:.2f} m/s² vs μg {mu_g:.2f}"


def test_throttle_on_turn_on_ice_builds_far_more_sideslip_than_on_asphalt() -> None:
    sideslip = {}
    for surface, smap in SURFACES.items():
        car = PyBulletCar(surface_map=smap)
        car.reset(speed=10.0)
        peak = 0.0
        for _ in range(40):
            s = car.step(0.6, 0.4)
            peak = max(peak, abs(math.atan2(s.vy, max(abs(s.vx), 0.1))))
        sideslip[surface] = math.degrees(peak)
    assert sideslip["ice"] > 20.0 and sideslip["ice"] > 5 * sideslip["asphalt"], sideslip


def test_at_low_speed_the_car_follows_the_kinematic_path() -> None:
    car = PyBulletCar()
    car.reset(speed=3.0)
    drive_at(car, 3.0, 0.3, 50)
    p = car.params
    tan_delta = math.tan(0.3 * p.max_steer_rad)
    # Kinematic single track at the CG: ω = v_x·tan δ / L and v_y = v_x·tan δ·l_r / L (no tyre slip).
    assert car.state.yaw_rate == pytest.approx(car.state.vx * tan_delta / p.wheelbase_m, rel=0.03)
    assert car.state.vy == pytest.approx(car.state.vx * tan_delta * p.cg_to_rear_m / p.wheelbase_m, rel=0.10)


def test_acceleration_and_top_speed_are_those_of_a_sedan() -> None:
    analytic = top_speed_mps(VehicleParams())
    assert 180 / 3.6 < analytic < 280 / 3.6
    car = PyBulletCar()
    car.reset()
    zero_to_100 = None
    while car.state.t < 60:
        car.step(1.0, 0.0)
        if zero_to_100 is None and car.state.vx >= 100 / 3.6:
            zero_to_100 = car.state.t
    assert zero_to_100 is not None and 5.0 < zero_to_100 < 10.0
    assert car.state.vx > 0.9 * analytic, f"{car.state.vx:.1f} m/s after 60 s at full throttle"


def test_stable_at_45_mps_with_steering() -> None:
    car = PyBulletCar()
    rest = car.reset(speed=45.0)
    worst_roll = 0.0
    for k in range(100):
        s = car.step(0.5, 0.06 * math.sin(0.4 * k))
        worst_roll = max(worst_roll, abs(s.roll))
        assert all(np.isfinite(s.state()))
        assert abs(s.z - rest.z) < 0.05
    assert worst_roll < math.radians(8)
    assert car.state.vx > 40.0


def test_a_car_at_rest_stays_at_rest() -> None:
    car = PyBulletCar()
    car.reset(x=5.0, y=-3.0, yaw=1.0)
    for _ in range(50):
        car.step(0.0, 0.0)
    assert math.hypot(car.state.x - 5.0, car.state.y + 3.0) < 1e-3 and car.state.speed < 1e-3


def run(car: PyBulletCar, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    car.reset(x=1.0, y=2.0, yaw=0.3, speed=12.0)
    return np.array([car.step(*rng.uniform(-1, 1, 2)).state() for _ in range(50)])


def test_runs_are_deterministic_and_resets_restore_the_snapshot() -> None:
    smap = SurfaceMap([Patch(np.array([[20, -50], [60, -50], [60, 50], [20, 50]]))])
    a, b = PyBulletCar(surface_map=smap), PyBulletCar(surface_map=smap)
    first = run(a, 7)
    assert np.array_equal(first, run(a, 7)), "reset + same commands must repeat bit for bit"
    assert np.array_equal(first, run(b, 7)), "a second client must repeat bit for bit"
    assert not np.array_equal(first, run(a, 8))


def test_the_surface_is_read_under_each_wheel() -> None:
    # Ice to the left of y = 0: a car driving along y = 0 has its left wheels on ice, its right on asphalt.
    smap = SurfaceMap([Patch(np.array([[-100, 0], [100, 0], [100, 50], [-100, 50]]))])
    car = PyBulletCar(surface_map=smap)
    car.reset(speed=5.0)
    wheels = car.step(0.0, 0.0).wheels
    assert wheels.surface == (cv.ICE, cv.ASPHALT, cv.ICE, cv.ASPHALT)
    assert wheels.mu == (cv.ICE_MU, cv.ASPHALT_MU, cv.ICE_MU, cv.ASPHALT_MU)
    assert sum(wheels.fz) == pytest.approx(car.params.mass_kg * G, rel=0.02)


def test_ackermann_turns_the_inner_wheel_more() -> None:
    left, right = ackermann_angles(0.3, VehicleParams())
    assert left > 0.3 > right > 0
    left, right = ackermann_angles(-0.3, VehicleParams())
    assert right < -0.3 < left < 0


def test_steering_rate_is_limited() -> None:
    car = PyBulletCar()
    car.reset(speed=10.0)
    car.step(0.0, 1.0)
    assert car.state.steer_rad == pytest.approx(car.params.max_steer_rate_rad_s * 0.1, rel=1e-6)


def test_rates_must_divide() -> None:
    with pytest.raises(ConfigError, match="physics_hz = 250: must be a multiple of control_hz"):
        Rates(physics_hz=250, control_hz=30)


def test_bullet_prints_nothing_on_stdout() -> None:
    code = "from s2s.core.sim import PyBulletCar; PyBulletCar().step(1.0, 0.0)"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout == "", out.stdout
