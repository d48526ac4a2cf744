"""Procedural WOMD-like scenes: road networks, several vehicles with human-like logs, road edges.

Kinds (weights in :data:`SCENE_KINDS`):
    intersection  two crossing two-way roads; vehicles go straight or turn left / right, some stop first
    curvy         a two-lane rural road of straights and curves (radius 25–400 m), oncoming traffic
    highway       a 2–4 lane one-way road with gentle curves at 20–38 m/s, lane changes
    uturn         a four-lane road on which the first vehicle makes a U-turn
    road-course   a race-track-like road (corners of 25–250 m radius, eased in) driven at 20–36 m/s and up to
                  0.45 g: the speed × curvature of a circuit, which everyday roads never ask (train set only)

Every vehicle's log is driven by :mod:`s2s.core.scenes.motion` along its route; vehicles whose logs would
overlap another's are dropped, so the logs themselves never collide. Vehicle 0 is the scene's ego.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from s2s.core import conventions as cv
from s2s.core.geometry import boxes_overlap
from s2s.core.scenes.motion import Drive, drive_along, speed_cap
from s2s.core.scenes.roads import Corridor, Path, build_path, from_points, join, union_edges
from s2s.core.scenes.scene import FIRST_STEP, Scene, SceneError, controllable

SCENE_KINDS = {"intersection": 0.4, "curvy": 0.25, "highway": 0.25, "uturn": 0.1}
ROAD_COURSE = "road-course"  # mixed into the train set only (scenes.sets)
TURNING_SCENE_KINDS = {"intersection-turn": 0.75, "uturn": 0.25}
LOG_CLEARANCE_M = 0.5  # logged vehicles keep at least this gap (on top of their boxes)

Route = tuple[Path, Drive]


def generate_scene(rng: np.random.Generator, kind: str, name: str, steps: int = 91, dt: float = 0.1,
                   vehicles: int = 6) -> Scene:
    """One scene of ``kind`` with up to ``vehicles`` vehicles, ``steps`` steps of ``dt`` seconds."""
    roads, routes, tags = _BUILDERS[kind](rng, vehicles)
    sizes = np.stack([_vehicle_size(rng) for _ in routes])
    logs = np.stack([_log(path, drive, steps, dt) for path, drive in routes])
    keep = _non_colliding(logs, sizes)
    lane_paths = {id(path): path for (path, _), k in zip(routes, keep) if k}  # vehicles share lanes
    lane_corridors = [] if kind in _LINES_ON_ROAD else \
        [Corridor(path, _LINE_HALF_WIDTH) for path in lane_paths.values()]
    edges = union_edges(roads, lane_corridors)
    logs, sizes = logs[keep], sizes[keep]
    valid = np.ones(logs.shape[:2], dtype=bool)
    scene = Scene(name, logs, valid, sizes, np.zeros(len(logs), bool), edges, dt, (kind, *tags))
    return scene.with_controlled(controllable(scene, FIRST_STEP))


# --- vehicles ---------------------------------------------------------------------------------------
_LANE_WIDTH = 3.5  # nominal lane width used for the lane corridors (m)
_LINE_HALF_WIDTH = 0.5 * _LANE_WIDTH + 1.2  # a vehicle route's own corridor (m to each side)
# Kinds whose routes keep their own corridors on the road by construction: testing that they add no edge
# would cost more than the rest of the scene.
_LINES_ON_ROAD = {ROAD_COURSE}


def _vehicle_size(rng: np.random.Generator) -> np.ndarray:
    """WOMD-like: mostly cars (4.7 × 1.9 m), some vans and trucks up to 6 × 2.5 m."""
    if rng.random() < 0.85:
        return np.array([np.clip(rng.normal(4.7, 0.4), 3.5, 5.5), np.clip(rng.normal(1.9, 0.12), 1.6, 2.2)])
    return np.array([rng.uniform(5.5, 6.0), rng.uniform(2.0, 2.5)])


def _log(path: Path, drive: Drive, steps: int, dt: float) -> np.ndarray:
    """``[T, 4]`` REFERENCE rows of a vehicle driving ``drive`` along ``path``."""
    s, v = drive_along(path, drive, steps, dt)
    xy, heading = path.at(s)
    return np.concatenate([xy, cv.wrap_angle(heading)[:, None], v[:, None]], axis=1)


def _non_colliding(logs: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """``[A]`` bool: greedily keep vehicles (ego first) whose boxes never overlap a kept one."""
    keep = np.zeros(len(logs), dtype=bool)
    half = sizes / 2 + LOG_CLEARANCE_M / 2
    for i in range(len(logs)):
        ok = True
        for j in np.flatnonzero(keep):
            a = _box(logs[i], half[i])
            b = _box(logs[j], half[j])
            if boxes_overlap(a, b).any():
                ok = False
                break
        keep[i] = ok
    return keep


def _box(log: np.ndarray, half: np.ndarray) -> tuple:
    return log[:, 0], log[:, 1], np.cos(log[:, 2]), np.sin(log[:, 2]), half[0], half[1]


def _drive(rng: np.random.Generator, start_s: float, cruise: float, *, stop_s: float | None = None,
           from_rest: bool = False) -> Drive:
    start = 0.0 if from_rest else cruise * rng.uniform(0.7, 1.0)
    return Drive(start_s, start, cruise, lateral_accel=rng.uniform(2.0, 3.5), braking=rng.uniform(2.0, 3.0),
                 stop_s=stop_s, dwell_s=rng.uniform(0.5, 2.5) if stop_s is not None else 0.0)


# --- kinds ------------------------------------------------------------------------------------------
Built = tuple[list[Corridor], list[Route], tuple[str, ...]]


def _straight_road(origin: np.ndarray, heading: float, half_length: float) -> Path:
    d = np.array([math.cos(heading), math.sin(heading)])
    start = origin - half_length * d
    return build_path(start[0], start[1], heading, [(2 * half_length, 0.0)])


def _intersection(rng: np.random.Generator, vehicles: int, force_turn: bool = False) -> Built:
    lane = rng.uniform(3.2, 3.8)
    lanes = {0: int(rng.integers(1, 3)), 1: int(rng.integers(1, 3))}
    headings = {0: rng.uniform(-math.pi, math.pi)}
    headings[1] = headings[0] + math.pi / 2 + rng.uniform(-0.3, 0.3)
    roads = [Corridor(_straight_road(np.zeros(2), headings[r], 260.0), lanes[r] * lane + 0.5) for r in (0, 1)]
    routes, tags = [], []
    for k in range(vehicles):
        road = int(rng.integers(2))
        heading_in = headings[road] + (math.pi if rng.random() < 0.5 else 0.0)
        turn = rng.choice(["left", "right"]) if (force_turn and k == 0) else \
            rng.choice(["straight", "left", "right"], p=[0.5, 0.25, 0.25])
        cruise = rng.uniform(6.0, 15.0)
        route, junction_s = _junction_route(rng, heading_in, headings[1 - road], lanes, road, lane, turn, cruise)
        stop = junction_s - lanes[1 - road] * lane - 3.0 if rng.random() < 0.4 else None
        lead = junction_s - cruise * rng.uniform(1.0, 5.0) - (0 if stop is None else 10.0)
        start_s = float(np.clip(lead, 0.0, junction_s - 5.0))
        routes.append((route, _drive(rng, start_s, cruise, stop_s=stop, from_rest=rng.random() < 0.15)))
        if k == 0:
            tags.append(f"turn-{turn}" if turn != "straight" else "straight")
    return roads, routes, tuple(tags)


def _junction_route(rng: np.random.Generator, heading_in: float, cross_heading: float, lanes: dict, road: int,
                    lane: float, turn: str, cruise: float) -> tuple[Path, float]:
    """A lane-level route through the junction at the origin and the arc length where it crosses it."""
    approach = 200.0
    d_in = np.array([math.cos(heading_in), math.sin(heading_in)])
    n_in = np.array([-d_in[1], d_in[0]])
    lane_in = int(rng.integers(lanes[road])) if turn == "straight" else (0 if turn == "left" else lanes[road] - 1)
    p_in = -(lane_in + 0.5) * lane * n_in  # right-hand traffic: lanes to the right of the centre line
    if turn == "straight":
        start = p_in - approach * d_in
        return build_path(start[0], start[1], heading_in, [(2 * approach, 0.0)]), approach
    # Exit heading: the crossing road's direction closest to a ±90° turn.
    target = heading_in + (math.pi / 2 if turn == "left" else -math.pi / 2)
    options = [cross_heading, cross_heading + math.pi]
    heading_out = min(options, key=lambda h: abs(cv.wrap_angle(h - target)))
    theta = float(cv.wrap_angle(heading_out - heading_in))
    d_out = np.array([math.cos(heading_out), math.sin(heading_out)])
    n_out = np.array([-d_out[1], d_out[0]])
    lane_out = 0 if turn == "left" else lanes[1 - road] - 1
    p_out = -(lane_out + 0.5) * lane * n_out
    # Corner point Q where the incoming and outgoing lane lines cross, then a fillet tangent to both.
    q = p_in + d_in * _line_param(p_in, d_in, p_out, d_out)
    radius = rng.uniform(6.0, 12.0) if turn == "right" else rng.uniform(10.0, 20.0)
    tangent = radius * math.tan(abs(theta) / 2)
    start = q - (approach + tangent) * d_in
    path = build_path(start[0], start[1], heading_in,
                      [(approach, 0.0), (radius * abs(theta), math.copysign(1 / radius, theta)), (approach, 0.0)])
    return path, approach + tangent


def _line_param(p: np.ndarray, d: np.ndarray, q: np.ndarray, e: np.ndarray) -> float:
    """``t`` with ``p + t·d`` on the line ``q + u·e``."""
    det = d[0] * (-e[1]) - d[1] * (-e[0])
    r = q - p
    return float((r[0] * (-e[1]) - r[1] * (-e[0])) / det)


def _curvy(rng: np.random.Generator, vehicles: int) -> Built:
    lane = rng.uniform(3.2, 3.8)
    pieces = _random_pieces(rng, 520.0, 0.45, (20.0, 120.0), (25.0, 400.0), (0.3, 2.0))
    base = _centred(build_path(0.0, 0.0, rng.uniform(-math.pi, math.pi), pieces))
    roads = [Corridor(base, lane + 0.5)]
    forward, oncoming = base.offset(-lane / 2), base.offset(lane / 2).reversed()
    routes = []
    for k in range(vehicles):
        cruise = rng.uniform(8.0, 25.0)
        if k == 0 or rng.random() < 0.6:
            routes.append((forward, _drive(rng, rng.uniform(0.0, 120.0), cruise)))
        else:
            routes.append((oncoming, _drive(rng, rng.uniform(0.0, 250.0), cruise)))
    return roads, routes, ()


def _random_pieces(rng: np.random.Generator, min_length: float, straight_odds: float, straight_m: tuple,
                   radius_m: tuple, angle_rad: tuple) -> list[tuple[float, float]]:
    """Pieces ``(length m, curvature 1/m)`` totalling at least ``min_length``: a straight (length uniform in
    ``straight_m``) with ``straight_odds``, else an arc (radius log-uniform in ``radius_m``, turning
    uniform in ``angle_rad``, either way)."""
    pieces, length = [], 0.0
    while length < min_length:
        if rng.random() < straight_odds:
            pieces.append((rng.uniform(*straight_m), 0.0))
        else:
            radius = math.exp(rng.uniform(math.log(radius_m[0]), math.log(radius_m[1])))
            angle = rng.uniform(*angle_rad)
            pieces.append((radius * angle, rng.choice([-1.0, 1.0]) / radius))
        length += pieces[-1][0]
    return pieces


def _highway(rng: np.random.Generator, vehicles: int) -> Built:
    lane = rng.uniform(3.5, 3.8)
    lanes = int(rng.integers(2, 5))
    pieces, length = [], 0.0
    while length < 700.0:
        if rng.random() < 0.5:
            pieces.append((rng.uniform(100.0, 300.0), 0.0))
        else:
            radius = rng.uniform(400.0, 1500.0)
            pieces.append((radius * rng.uniform(0.05, 0.4), rng.choice([-1.0, 1.0]) / radius))
        length += pieces[-1][0]
    base = _centred(build_path(0.0, 0.0, rng.uniform(-math.pi, math.pi), pieces))
    roads = [Corridor(base, lanes * lane / 2 + 1.0)]
    centres = [(i - (lanes - 1) / 2) * lane for i in range(lanes)]
    routes, tags = [], []
    for k in range(vehicles):
        i = int(rng.integers(lanes))
        offset = np.full(len(base.s), centres[i])
        if lanes > 1 and rng.random() < (0.5 if k == 0 else 0.25):
            j = i + 1 if i == 0 or (i < lanes - 1 and rng.random() < 0.5) else i - 1
            s_change, span = rng.uniform(60.0, 250.0), rng.uniform(50.0, 120.0)
            offset = offset + (centres[j] - centres[i]) * _smoothstep((base.s - s_change) / span)
            if k == 0:
                tags.append("lane-change")
        cruise = rng.uniform(20.0, 38.0)  # up to the Putnam reference lap's top speed
        routes.append((base.offset(offset), _drive(rng, rng.uniform(0.0, 250.0), cruise)))
    return roads, routes, tuple(tags)


def _uturn(rng: np.random.Generator, vehicles: int) -> Built:
    lane = rng.uniform(3.2, 3.8)
    heading = rng.uniform(-math.pi, math.pi)
    road = _straight_road(np.zeros(2), heading, 250.0)
    roads = [Corridor(road, 2 * lane + 0.5)]
    radius = rng.uniform(5.0, 8.0)
    d = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-d[1], d[0]])
    start = -(lane / 2) * n - 120.0 * d
    turn = build_path(start[0], start[1], heading, [(120.0, 0.0), (math.pi * radius, 1 / radius)])
    # After the arc the car is 2R to the left of where it began; merge into the outer opposite lane.
    lateral_after = -lane / 2 + 2 * radius
    exit_base = build_path(turn.xy[-1, 0], turn.xy[-1, 1], heading + math.pi, [(150.0, 0.0)])
    shift = (lateral_after - 1.5 * lane) * _smoothstep((exit_base.s - 5.0) / 25.0)
    ego = join(turn, exit_base.offset(shift))
    routes = [(ego, _drive(rng, rng.uniform(80.0, 110.0), rng.uniform(5.0, 10.0)))]  # turns 10–40 m ahead
    forward, oncoming = road.offset(-lane * 1.5), road.offset(lane * 0.5).reversed()
    for _ in range(vehicles - 1):
        path = forward if rng.random() < 0.5 else oncoming
        routes.append((path, _drive(rng, rng.uniform(0.0, 300.0), rng.uniform(6.0, 14.0))))
    return roads, routes, ("turn-u",)


_COURSE_CRUISE = (20.0, 36.0)  # m/s, up to a circuit's straights
_COURSE_ROOM_M = 380.0  # road left after a start: a 91-step scene at the top cruise speed, and a margin


def _road_course(rng: np.random.Generator, vehicles: int) -> Built:
    """One 9–13 m wide road of straights and corners; every vehicle keeps its own line across it, at its own
    cruise speed and lateral-acceleration limit, starting at the speed its line allows there."""
    width = rng.uniform(9.0, 13.0)
    base = course_centre(rng, width)
    roads = [Corridor(base, width / 2)]
    spread = width / 2 - _LINE_HALF_WIDTH  # a line's own corridor stays on the road
    routes = []
    for _ in range(vehicles):
        line = base.offset(rng.uniform(-spread, spread))
        start_s = rng.uniform(0.0, line.length - _COURSE_ROOM_M)
        drive = Drive(start_s, 0.0, rng.uniform(*_COURSE_CRUISE), lateral_accel=rng.uniform(2.5, 4.5),
                      braking=rng.uniform(2.5, 4.0))
        start = float(np.interp(start_s, line.s, speed_cap(line, drive, stop=False))) * rng.uniform(0.85, 1.0)
        routes.append((line, dataclasses.replace(drive, start_speed=start)))
    return roads, routes, ()


def course_centre(rng: np.random.Generator, width: float, attempts: int = 20) -> Path:
    """A ≥ 700 m centre line of straights and eased corners, with at least one corner, that never comes
    back within two road widths of itself (a road that crosses itself has edges across its own lane)."""
    for _ in range(attempts):
        pieces = _random_pieces(rng, 700.0, 0.4, (50.0, 300.0), (25.0, 250.0), (0.3, 2.8))
        base = _centred(build_path(0.0, 0.0, rng.uniform(-math.pi, math.pi), _eased(pieces)))
        if any(kappa for _, kappa in pieces) and not _comes_back(base, 2 * width):
            return base
    raise SceneError(f"no road course keeping clear of itself in {attempts} draws")


def _comes_back(path: Path, clearance: float, spacing: float = 5.0) -> bool:
    """Whether two points of ``path`` farther apart along it than π·clearance lie within ``clearance``."""
    s = np.arange(0.0, path.length, spacing)
    xy, _ = path.at(s)
    gap = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    apart = np.abs(s[:, None] - s[None]) > math.pi * clearance
    return bool((apart & (gap < clearance)).any())


def _eased(pieces: list[tuple[float, float]], ramp_m: float = 30.0, parts: int = 6) -> list[tuple[float, float]]:
    """``pieces`` (length m, curvature 1/m) with each change of curvature spread linearly over the first
    ``ramp_m`` of the piece it leads into (half of a shorter piece), as a circuit's transition curves do: a
    step in curvature is a step in steering no car can make."""
    out, previous = [], 0.0
    for length, kappa in pieces:
        ramp = min(ramp_m, 0.5 * length)
        out += [(ramp / parts, previous + (kappa - previous) * (k + 0.5) / parts) for k in range(parts)]
        out.append((length - ramp, kappa))
        previous = kappa
    return out


def _centred(path: Path) -> Path:
    """The path moved so its bounding box is centred on the origin (float32-friendly coordinates)."""
    return from_points(path.xy - (path.xy.min(0) + path.xy.max(0)) / 2)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


_BUILDERS: dict[str, Callable[[np.random.Generator, int], Built]] = {
    "intersection": _intersection,
    "intersection-turn": lambda rng, n: _intersection(rng, n, force_turn=True),
    "curvy": _curvy,
    "highway": _highway,
    "uturn": _uturn,
    ROAD_COURSE: _road_course,
}
