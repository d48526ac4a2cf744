"""Surface maps, patch geometry, and the data-collection driver's maneuvers and supervision."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from s2s.core import conventions as cv
from s2s.core.driving.arena import MixedLayoutConfig, surface_layout
from s2s.core.driving.maneuvers import MANEUVERS, ManeuverConfig, sample_maneuver
from s2s.core.driving.session import DriverConfig, drive
from s2s.core.driving.supervisor import Supervisor, SupervisorConfig
from s2s.core.errors import ConfigError
from s2s.core.geometry import point_in_polygon, span_polygon
from s2s.core.sim import Patch, PyBulletCar, SurfaceMap, SurfaceTypes


def test_a_span_along_a_straight_centre_line_is_a_rectangle() -> None:
    centre = np.stack([np.linspace(0, 100, 101), np.zeros(101)], axis=1)
    poly = span_polygon(centre, 20, 40, -2, 3)
    assert point_in_polygon(30, 0, poly) and point_in_polygon(21, 2.9, poly)
    assert not point_in_polygon(19, 0, poly) and not point_in_polygon(30, 3.1, poly)
    assert not point_in_polygon(30, -2.1, poly)


def test_a_span_follows_a_curve() -> None:
    angle = np.linspace(0, math.pi, 200)
    centre = 50 * np.stack([np.cos(angle), np.sin(angle)], axis=1)  # counter-clockwise half circle, r = 50
    patch = Patch.span(centre, s0=0.0, s1=50 * math.pi / 2, d0=-1.0, d1=1.0)
    assert patch.contains(50 * math.cos(0.5), 50 * math.sin(0.5))
    assert not patch.contains(50 * math.cos(2.0), 50 * math.sin(2.0))  # beyond s1
    assert not patch.contains(45 * math.cos(0.5), 45 * math.sin(0.5))  # left of d1 (towards the centre)


def test_later_patches_win_and_the_base_fills_the_rest() -> None:
    big = Patch(np.array([[0, 0], [100, 0], [100, 100], [0, 100]]), cv.ICE)
    hole = Patch(np.array([[40, 40], [60, 40], [60, 60], [40, 60]]), cv.ASPHALT)
    smap = SurfaceMap([big, hole])
    assert smap.surface_at(10, 10) == cv.ICE and smap.surface_at(50, 50) == cv.ASPHALT
    assert smap.surface_at(-5, 50) == cv.ASPHALT
    huge = SurfaceMap([Patch(np.array([[-1e5, -1e5], [1e5, -1e5], [1e5, 1e5], [-1e5, 1e5]]), cv.ICE), hole])
    assert huge.surface_at(50, 50) == cv.ASPHALT and huge.surface_at(1e4, -3e4) == cv.ICE


def test_bad_patch_polygons_are_refused() -> None:
    with pytest.raises(ValueError, match="at least 3 finite"):
        Patch(np.array([[0, 0], [1, 1]]))
    with pytest.raises(ValueError, match="at least 3 finite"):
        Patch(np.array([[0, 0], [1, np.nan], [2, 0]]))


def test_the_mixed_layout_is_seeded_and_covers_a_share_of_the_arena() -> None:
    cfg = MixedLayoutConfig()
    a = surface_layout("mixed", 1000, np.random.default_rng(1), cfg, SurfaceTypes())
    b = surface_layout("mixed", 1000, np.random.default_rng(1), cfg, SurfaceTypes())
    assert [p.polygon.tolist() for p in a.patches] == [p.polygon.tolist() for p in b.patches]
    grid = np.linspace(-495, 495, 100)
    ice = np.mean([a.surface_at(x, y) == cv.ICE for x in grid for y in grid])
    assert 0.15 < ice < 0.5
    assert surface_layout("ice", 1000, np.random.default_rng(1), cfg, SurfaceTypes()).surface_at(3, 4) == cv.ICE


def test_every_maneuver_gives_finite_references() -> None:
    rng = np.random.default_rng(0)
    cfg = ManeuverConfig()
    seen = set()
    for _ in range(400):
        grip = float(rng.choice([cv.ASPHALT_MU, cv.ICE_MU]))
        m = sample_maneuver(rng, cfg, speed=float(rng.uniform(0, 30)), grip=grip)
        seen.add(m.kind)
        for t in np.linspace(0, m.duration, 7):
            ref = m.reference(float(t), 10.0)
            if ref is not None:
                assert math.isfinite(ref.speed) and math.isfinite(ref.curvature)
    assert seen == set(MANEUVERS)
    with pytest.raises(ConfigError, match="ManeuverConfig.weights"):
        ManeuverConfig(weights=(1.0, 2.0))


def test_the_supervisor_ends_episodes_on_exit_spin_and_time() -> None:
    car = PyBulletCar()
    sup = Supervisor(SupervisorConfig(arena_m=200, margin_m=30, episode_s=5), np.random.default_rng(0))
    assert sup.end_reason(car.reset(x=150)) == "exit"
    rolling = car.reset(speed=10.0)
    assert sup.end_reason(dataclasses.replace(rolling, vy=30.0)) == "spin"  # sideslip 1.25 rad
    assert sup.end_reason(dataclasses.replace(rolling, yaw_rate=2.5)) == "spin"
    s = car.reset()
    for _ in range(50):
        s = car.step(0.0, 0.0)
    assert sup.end_reason(s) == "time"
    near_edge = car.reset(x=90, yaw=0.0, speed=10.0)
    turn = sup.override(near_edge, grip=1.0)
    assert turn is not None and turn.curvature != 0
    assert sup.override(car.reset(x=90, yaw=math.pi, speed=10.0), grip=1.0) is None  # already heading home


def test_a_driving_session_stays_in_the_arena_and_covers_the_speed_range() -> None:
    rng = np.random.default_rng(4)
    cfg = DriverConfig()
    car = PyBulletCar(surface_map=SurfaceMap())
    steps = list(drive(car, 2400, cfg, rng))
    speeds = np.array([s.state.vx for s in steps])
    half = cfg.supervisor.arena_m / 2
    assert all(abs(s.state.x) <= half and abs(s.state.y) <= half for s in steps)
    assert speeds.max() > 25 and np.percentile(speeds, 10) < 8
    assert len({s.maneuver for s in steps}) >= 6
    assert all(abs(s.tau) <= 1 and abs(s.delta) <= 1 for s in steps)
