"""Scenes from GPUDrive / Waymax scenario JSON (GPUDrive's ``process_waymo_files.py`` format; docs/scenes.md).

One file holds one scene: per object 91 steps (10 Hz) of ``position`` ``{x, y[, z]}`` (m, WOMD global frame),
``heading`` (rad), ``velocity`` ``{x, y}`` (m/s), ``valid``, plus ``length``/``width`` (m) and ``type``; per road
a ``geometry`` polyline and a ``type``. Invalid steps are ``valid = false`` and filled with ``ERR_VAL``. Old files
(GPUDrive v0.1/v0.2) lack ``z``, ``height``, ``id``, ``mark_as_expert``, ``scenario_id`` and ``metadata`` and may
hold unwrapped headings; only the keys read here are required.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from s2s.core.conventions import wrap_angle
from s2s.core.scenes.scene import FIRST_STEP, Scene, SceneError, controllable

DT = 0.1
ERR_VAL = -1e4  # GPUDrive's fill for the position, heading and velocity of an invalid step
ROAD_EDGE_TYPE = "road_edge"
ROAD_EDGE_ELEMENT_IDS = (15, 16)  # Waymax MapElementIds: road-edge boundary, road-edge median
SMOOTH_WINDOW = 9  # steps (0.8 s at 10 Hz)
MIN_SMOOTH_RUN = 3  # a quadratic needs three points; shorter runs stay as logged


def load_gpudrive_scene(path: Path) -> Scene:
    """Read one scenario JSON into a :class:`Scene` in a local frame; any defect raises :class:`SceneError`.

    Keeps the objects of type ``"vehicle"`` in file order. ``traj`` holds the smoothed log (:func:`smooth_track`)
    with invalid steps zeroed; the frame is the file's frame shifted by the mean of the vehicles' valid positions
    and the road-edge points, so coordinates stay small. An agent is controlled when it is not
    ``mark_as_expert``, valid from ``scene.FIRST_STEP`` to the end (the steps before seed the dynamics
    history), and its smoothed path is at least ``scene.MIN_PATH_M`` long.
    """
    path = Path(path)
    try:
        return _scene_from_json(_read_json(path), path.stem)
    except SceneError as err:
        raise SceneError(f"GPUDrive scene {path}: {err}") from None


def load_gpudrive_dir(paths: list[Path]) -> list[Scene]:
    """Scenes from files and folders (a folder contributes its ``*.json``, sorted by name), in the given order."""
    files: list[Path] = []
    for path in map(Path, paths):
        if path.is_dir():
            files.extend(sorted(path.glob("*.json")))
        elif path.is_file():
            files.append(path)
        else:
            raise SceneError(f"GPUDrive scenes: {path} is neither a file nor a folder")
    if not files:
        raise SceneError(f"GPUDrive scenes: no *.json files in {', '.join(map(str, paths)) or 'an empty list'}")
    return [load_gpudrive_scene(f) for f in files]


def smooth_track(
    xy: np.ndarray, yaw: np.ndarray, speed: np.ndarray, valid: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smooth one agent's log over each contiguous valid run; invalid steps pass through (yaw only wrapped).

    Args: ``xy [T, 2]`` (m), ``yaw [T]`` (rad), ``speed [T]`` (m/s), ``valid [T]`` bool, ``dt`` (s).
    Returns: ``(xy [T, 2], yaw [T], speed [T])``, yaw wrapped to [-π, π), speed ≥ 0.

    Logged WOMD positions carry tracker noise, and differencing them amplifies it (finite-difference
    accelerations reach ±100 m/s²). Each step is replaced by a local quadratic least-squares fit
    (Savitzky–Golay, degree 2) over ``SMOOTH_WINDOW`` steps, evaluated at that step: the fit's value is the
    position and its slope the velocity, so speed is the norm of the smoothed positions' derivative. The window is
    centred where the run allows; near a run's ends it keeps its full length and slides inwards (the fit is
    evaluated off-centre) instead of shrinking, because a shrunken window at the first step leaves the start speed
    about 2.5× noisier, while the sliding one costs only some centimetres and tenths of a m/s of bias at the end
    steps of tight turns (3 cm, 0.6 m/s on a 10 m radius at 10 m/s). A run shorter
    than the window is fitted as a whole; a run shorter than ``MIN_SMOOTH_RUN`` steps stays as logged.

    The heading always comes from the log, never from the direction of motion: it is unwrapped, smoothed with the
    same fit and re-wrapped. So where a vehicle reverses (faster than 1 m/s with its motion more than 90° from
    its heading) the logged heading is kept, and at standstill, where the motion direction is noise, too.
    """
    xy, yaw, speed = np.array(xy, np.float64), np.array(yaw, np.float64), np.array(speed, np.float64)
    for start, stop in _valid_runs(valid):
        if stop - start < MIN_SMOOTH_RUN:
            continue
        value, slope = _quadratic_fit(stop - start, dt)
        run = slice(start, stop)
        speed[run] = np.linalg.norm(slope @ xy[run], axis=1)
        xy[run] = value @ xy[run]
        yaw[run] = value @ np.unwrap(yaw[run])
    return xy, wrap_angle(yaw), speed


# --- parsing --------------------------------------------------------------------------------------------
# Every check raises SceneError with what is wrong; load_gpudrive_scene prefixes the file.


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except OSError as err:
        raise SceneError(f"unreadable ({err.strerror or err})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise SceneError(f"not valid JSON ({err})") from None
    except RecursionError:
        raise SceneError("nested too deeply to be a scenario") from None
    if not isinstance(data, dict):
        raise SceneError(f"top level is {_show(data)}, expected a JSON object")
    return data


def _scene_from_json(data: dict, stem: str) -> Scene:
    name = data.get("name", stem)
    if not isinstance(name, str):
        raise SceneError(f"'name' is {_show(name)}, expected a string")
    vehicles = _vehicles(_list(data, "objects", "top level"))
    steps = {len(v["valid"]) for v in vehicles}
    if len(steps) > 1:
        raise SceneError(f"vehicles have different numbers of steps: {sorted(steps)}")
    if steps == {0}:
        raise SceneError("vehicles have no steps")
    edges = _road_edges(_list(data, "roads", "top level"))
    xy, yaw, speed, valid = (np.stack([v[k] for v in vehicles]) for k in ("xy", "yaw", "speed", "valid"))
    offset = _mean_point(np.concatenate([xy[valid], edges.reshape(-1, 2)]))
    traj = _smoothed_traj(xy - offset, yaw, speed, valid)
    size = np.array([[v["length"], v["width"]] for v in vehicles])
    scene = Scene(name, traj, valid, size, np.zeros(len(vehicles), bool), edges - np.tile(offset, 2), DT,
                  ("gpudrive",))
    expert = np.array([v["expert"] for v in vehicles])
    return scene.with_controlled(controllable(scene, FIRST_STEP) & ~expert)


def _mean_point(points: np.ndarray) -> np.ndarray:
    """Mean of ``points [N, 2]`` (m); the origin when there are none (a scene of never-valid vehicles)."""
    return points.mean(axis=0) if len(points) else np.zeros(2)


def _smoothed_traj(xy: np.ndarray, yaw: np.ndarray, speed: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``[A, T, 2]``, ``[A, T]``, ``[A, T]``, ``[A, T]`` → ``traj [A, T, 4]`` (REFERENCE), invalid steps zero."""
    traj = np.zeros(xy.shape[:2] + (4,))
    for a in range(len(xy)):
        sxy, syaw, sspeed = smooth_track(xy[a], yaw[a], speed[a], valid[a], DT)
        traj[a] = np.column_stack([sxy, syaw, sspeed])
    traj[~valid] = 0.0
    return _backfilled_history(traj, valid)


def _backfilled_history(traj: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``traj [A, T, 4]`` with the invalid steps before ``FIRST_STEP`` of every agent that is valid from
    there to the end filled in: constant velocity backwards from the first step of that valid run. Those
    steps only seed the dynamics history of a controlled vehicle (control starts at ``FIRST_STEP``), and a
    car that appeared in the log a little late is still a car to control; ``valid`` stays as logged."""
    out = traj.copy()
    for a in np.flatnonzero(valid[:, FIRST_STEP:].all(axis=1) & ~valid[:, :FIRST_STEP].all(axis=1)):
        first = int(np.flatnonzero(~valid[a, :FIRST_STEP + 1])[-1]) + 1  # the valid run reaching FIRST_STEP
        x, y, yaw, speed = traj[a, first]
        back = (first - np.arange(first)) * DT
        out[a, :first] = np.column_stack([x - speed * back * np.cos(yaw), y - speed * back * np.sin(yaw),
                                          np.full(first, yaw), np.full(first, speed)])
    return out


def _vehicles(objects: list) -> list[dict[str, Any]]:
    """The parsed vehicles among ``objects``; each a dict of ``xy [T, 2]``, ``yaw [T]``, ``speed [T]``,
    ``valid [T]``, ``length``, ``width``, ``expert``."""
    vehicles = []
    for i, obj in enumerate(objects):
        where = f"object {i}"
        if not isinstance(obj, dict):
            raise SceneError(f"{where} is {_show(obj)}, expected a JSON object")
        if obj.get("type") == "vehicle":
            vehicles.append(_vehicle(obj, where))
    if not vehicles:
        raise SceneError(f"none of its {len(objects)} objects is of type 'vehicle'")
    return vehicles


def _vehicle(obj: dict, where: str) -> dict[str, Any]:
    xy = _points(_list(obj, "position", where), f"{where} 'position'")
    steps = len(xy)
    yaw = _numbers(_list(obj, "heading", where, steps), f"{where} 'heading'")
    velocity = _points(_list(obj, "velocity", where, steps), f"{where} 'velocity'")
    valid = np.array(_flags(_list(obj, "valid", where, steps), f"{where} 'valid'"), bool)
    # A step flagged valid that still carries the ERR_VAL fill was never observed.
    filled = np.isclose(np.column_stack([xy, yaw, velocity]), ERR_VAL, rtol=0.0, atol=1e-3).any(axis=1)
    expert = obj.get("mark_as_expert", False)
    if not isinstance(expert, bool):
        raise SceneError(f"{where} 'mark_as_expert' is {_show(expert)}, expected true or false")
    return {"xy": xy, "yaw": yaw, "speed": np.linalg.norm(velocity, axis=1), "valid": valid & ~filled,
            "length": _positive(obj, "length", where), "width": _positive(obj, "width", where), "expert": expert}


def _road_edges(roads: list) -> np.ndarray:
    """``[S, 4]`` segments (x0, y0, x1, y1) between consecutive points of every road-edge polyline, m."""
    segments = [np.zeros((0, 4))]
    for i, road in enumerate(roads):
        where = f"road {i}"
        if not isinstance(road, dict):
            raise SceneError(f"{where} is {_show(road)}, expected a JSON object")
        if road.get("type") == ROAD_EDGE_TYPE or road.get("map_element_id") in ROAD_EDGE_ELEMENT_IDS:
            points = _points(_list(road, "geometry", where), f"{where} 'geometry'")
            seg = np.column_stack([points[:-1], points[1:]])
            # A repeated point gives a zero-length segment: a wall with no direction, useless to collide with.
            segments.append(seg[np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) > 0])
    return np.concatenate(segments)


def _get(container: dict, key: str, where: str) -> Any:
    if key not in container:
        raise SceneError(f"{where} has no {key!r}")
    return container[key]


def _list(container: dict, key: str, where: str, length: int | None = None) -> list:
    value = _get(container, key, where)
    if not isinstance(value, list):
        raise SceneError(f"{where} {key!r} is {_show(value)}, expected a list")
    if length is not None and len(value) != length:
        raise SceneError(f"{where} {key!r} has {len(value)} entries but 'position' has {length}")
    return value


def _points(entries: list, where: str) -> np.ndarray:
    """``[N, 2]`` from a list of ``{x, y[, z]}`` objects (z dropped)."""
    out = np.zeros((len(entries), 2))
    for k, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise SceneError(f"{where} entry {k} is {_show(entry)}, expected an object with 'x' and 'y'")
        out[k] = [_number(_get(entry, axis, f"{where} entry {k}"), f"{where} entry {k} {axis!r}") for axis in "xy"]
    return out


def _numbers(entries: list, where: str) -> np.ndarray:
    return np.array([_number(v, f"{where} entry {k}") for k, v in enumerate(entries)], np.float64)


def _flags(entries: list, where: str) -> list[bool]:
    for k, v in enumerate(entries):
        if not isinstance(v, bool):
            raise SceneError(f"{where} entry {k} is {_show(v)}, expected true or false")
    return entries


def _positive(obj: dict, key: str, where: str) -> float:
    value = _number(_get(obj, key, where), f"{where} {key!r}")
    if value <= 0:
        raise SceneError(f"{where} {key!r} is {value}, expected a positive length in metres")
    return value


def _number(value: Any, where: str) -> float:
    # bool is an int in Python, but `true` where a coordinate belongs is a broken file.
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SceneError(f"{where} is {_show(value)}, expected a finite number")
    return float(value)


def _show(value: Any) -> str:
    """A JSON value for an error message, cut short: the message is one line."""
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


# --- smoothing ------------------------------------------------------------------------------------------


def _valid_runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` step ranges of the maximal runs of True in ``valid [T]``."""
    edges = np.diff(np.concatenate([[0], np.asarray(valid, np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


@lru_cache(maxsize=64)
def _quadratic_fit(steps: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(value, slope)``, each ``[steps, steps]``: row i maps a run's samples to the local quadratic fit's value
    and derivative (per second) at step i. Cached: most runs span the whole 91-step log."""
    width = min(SMOOTH_WINDOW, steps)
    value, slope = np.zeros((steps, steps)), np.zeros((steps, steps))
    for i in range(steps):
        lo = min(max(0, i - width // 2), steps - width)
        tau = (np.arange(lo, lo + width) - i) * dt
        # Least squares of [1, τ, τ²]: the pseudo-inverse's first rows give the fit's value and slope at τ = 0.
        fit = np.linalg.pinv(np.column_stack([np.ones(width), tau, tau**2]))
        value[i, lo:lo + width], slope[i, lo:lo + width] = fit[0], fit[1]
    value.flags.writeable = slope.flags.writeable = False
    return value, slope
