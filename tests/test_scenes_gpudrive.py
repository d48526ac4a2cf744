"""GPUDrive scenario JSON → Scene: the project fixtures, malformed files, log smoothing, scene figures."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

from s2s.core.conventions import wrap_angle
from s2s.core.scenes.gpudrive import load_gpudrive_dir, load_gpudrive_scene, smooth_track
from s2s.core.scenes.render import render_scenes
from s2s.core.scenes.scene import MIN_PATH_M, SceneError
from tests.conftest import REPO

# GPUDrive's test scenes (MIT, notice beside them), in the minimal old key set.
FIXTURES = REPO / "tests" / "data" / "gpudrive-format"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
DT = 0.1


def vehicle(xy: np.ndarray, heading: np.ndarray, expert: bool = False) -> dict:
    """A vehicle object in GPUDrive's JSON layout, velocities by finite differences of ``xy [T, 2]``."""
    vel = np.gradient(xy, DT, axis=0) if len(xy) > 1 else np.zeros_like(xy)
    return {"position": [{"x": x, "y": y, "z": 0.0} for x, y in xy.tolist()],
            "heading": heading.tolist(),
            "velocity": [{"x": x, "y": y} for x, y in vel.tolist()],
            "valid": [True] * len(xy), "width": 2.0, "length": 4.5, "type": "vehicle", "mark_as_expert": expert}


def straight_scene() -> dict:
    """Two vehicles driving east at 10 m/s for 3 s, one a marked expert, a pedestrian, a road edge."""
    t = np.arange(31) * DT
    xy = np.column_stack([1000.0 + 10.0 * t, np.full_like(t, -2000.0)])
    pedestrian = {**vehicle(xy[:, ::-1], np.zeros(31)), "type": "pedestrian"}
    edge = {"geometry": [{"x": 990.0, "y": -2004.0}, {"x": 1040.0, "y": -2004.0}], "type": "road_edge"}
    lane = {"geometry": [{"x": 990.0, "y": -2000.0}, {"x": 1040.0, "y": -2000.0}], "type": "lane"}
    single = {"geometry": [{"x": 0.0, "y": 0.0}], "type": "road_edge"}
    return {"name": "straight", "objects": [vehicle(xy, np.zeros(31)), pedestrian,
                                            vehicle(xy + [0.0, 3.0], np.zeros(31), expert=True)],
            "roads": [edge, lane, single], "tl_states": {}}


def write(tmp_path: Path, data: dict | str, name: str = "scene.json") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


# --- the project fixtures -------------------------------------------------------------------------------


def test_agent_agent_fixture_imports_two_unit_vehicles_with_wrapped_headings() -> None:
    scene = load_gpudrive_scene(FIXTURES / "agent-agent-collision.json")
    assert (scene.agents, scene.steps) == (2, 1)
    np.testing.assert_array_equal(scene.size, [[1.0, 1.0], [1.0, 1.0]])
    assert ((-math.pi <= scene.traj[..., 2]) & (scene.traj[..., 2] < math.pi)).all()
    assert scene.traj[0, 0, 2] == pytest.approx(90.0 - 14 * 2 * math.pi)  # the file's unwrapped 90 rad
    # Demeaning moves both cars by the same offset, so they stay 5 m apart; one step is too short to control.
    assert scene.traj[1, 0, :2] - scene.traj[0, 0, :2] == pytest.approx([0.0, 5.0])
    assert scene.edges.shape == (2, 4) and not scene.controlled.any()
    assert scene.tags == ("gpudrive",) and scene.dt == DT


def test_road_edge_fixture_has_one_diagonal_edge_segment() -> None:
    scene = load_gpudrive_scene(FIXTURES / "agent-road-edge-collision.json")
    assert scene.agents == 1 and scene.size.tolist() == [[1.0, 1.0]]
    assert scene.edges.shape == (1, 4)
    # The file's segment runs (10, 10) → (−10, −10) with the car at the origin: both move by the same offset.
    offset = -scene.traj[0, 0, :2]
    x0, y0, x1, y1 = scene.edges[0]
    assert [x0, y0, x1, y1] == pytest.approx([10 - offset[0], 10 - offset[1], -10 - offset[0], -10 - offset[1]])
    assert math.hypot(x1 - x0, y1 - y0) == pytest.approx(28.28, abs=0.01)
    assert math.atan2(y1 - y0, x1 - x0) == pytest.approx(-3 * math.pi / 4)


def test_a_folder_loads_every_json_in_name_order() -> None:
    scenes = load_gpudrive_dir([FIXTURES])
    assert [s.agents for s in scenes] == [2, 1]


# --- scenes built here ----------------------------------------------------------------------------------


def test_vehicles_only_demeaned_and_experts_not_controlled(tmp_path: Path) -> None:
    scene = load_gpudrive_scene(write(tmp_path, straight_scene()))
    assert scene.name == "straight" and scene.agents == 2  # the pedestrian is dropped
    points = np.concatenate([scene.traj[scene.valid][:, :2], scene.edges.reshape(-1, 2)])
    assert points.mean(axis=0) == pytest.approx([0.0, 0.0], abs=1e-9)
    assert scene.edges.shape == (1, 4)  # the lane and the one-point edge are not edges
    assert scene.controlled.tolist() == [True, False]
    assert scene.path_length(0) >= MIN_PATH_M
    assert scene.traj[0, :, 3] == pytest.approx(np.full(31, 10.0))


def test_missing_name_falls_back_to_the_file_stem_and_err_val_steps_are_invalid(tmp_path: Path) -> None:
    data = straight_scene()
    del data["name"]
    data["objects"][0]["position"][15] = {"x": -10000.0, "y": -10000.0}
    scene = load_gpudrive_scene(write(tmp_path, data, "womd_17.json"))
    assert scene.name == "womd_17"
    assert not scene.valid[0, 15] and scene.valid[0].sum() == 30
    assert not scene.controlled[0]  # invalid after the first control step: not controlled
    assert np.abs(scene.traj[scene.valid][:, :2]).max() < 100.0  # the fill did not enter the mean


def test_a_vehicle_that_appears_before_the_first_control_step_is_controlled_with_a_filled_history(
        tmp_path: Path) -> None:
    data = straight_scene()
    for k in range(4):  # appears in the log at step 4, before control starts (step 10)
        data["objects"][0]["valid"][k] = False
    scene = load_gpudrive_scene(write(tmp_path, data))
    assert scene.controlled[0] and not scene.valid[0, :4].any()
    steps = np.diff(scene.traj[0, :12, 0])  # the filled steps continue the log at its 10 m/s
    assert steps == pytest.approx(np.full(11, 1.0), abs=0.05)


def _malformed() -> dict[str, object]:
    base = straight_scene()

    def edit(change) -> dict:
        data = copy.deepcopy(base)
        change(data)
        return data

    return {
        "truncated JSON": json.dumps(base)[:200],
        "top level is a list": "[1, 2]",
        "objects missing": edit(lambda d: d.pop("objects")),
        "empty objects": edit(lambda d: d.update(objects=[])),
        "no vehicles": edit(lambda d: d.update(objects=[d["objects"][1]])),
        "position length mismatch": edit(lambda d: d["objects"][0]["position"].pop()),
        "steps differ across vehicles": edit(lambda d: [d["objects"][2][k].pop() for k in
                                                        ("position", "heading", "velocity", "valid")]),
        "string for a number": edit(lambda d: d["objects"][0]["position"][3].update(x="12.5")),
        "string for a heading": edit(lambda d: d["objects"][0]["heading"].__setitem__(2, "north")),
        "bool for a coordinate": edit(lambda d: d["objects"][0]["velocity"][0].update(y=True)),
        "point is a list": edit(lambda d: d["objects"][0]["position"].__setitem__(0, [1.0, 2.0])),
        "missing y": edit(lambda d: d["objects"][0]["position"][0].pop("y")),
        "valid is a number": edit(lambda d: d["objects"][0]["valid"].__setitem__(0, 1)),
        "negative width": edit(lambda d: d["objects"][0].update(width=-1.0)),
        "missing length": edit(lambda d: d["objects"][0].pop("length")),
        "roads missing": edit(lambda d: d.pop("roads")),
        "road geometry not a list": edit(lambda d: d["roads"][0].update(geometry={"x": 0, "y": 0})),
        "object is a string": edit(lambda d: d["objects"].append("car")),
    }


@pytest.mark.parametrize("case", list(_malformed()))
def test_malformed_files_raise_a_one_line_scene_error_naming_the_file(tmp_path: Path, case: str) -> None:
    path = write(tmp_path, _malformed()[case], "broken-17.json")
    with pytest.raises(SceneError) as err:
        load_gpudrive_scene(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_dir_loader_rejects_missing_paths_and_empty_folders(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match="neither a file nor a folder"):
        load_gpudrive_dir([tmp_path / "nope"])
    with pytest.raises(SceneError, match="no \\*.json"):
        load_gpudrive_dir([tmp_path])


# --- smoothing ------------------------------------------------------------------------------------------


def _fd_accel(xy: np.ndarray) -> np.ndarray:
    """Finite-difference longitudinal acceleration ``[T-2]`` (m/s²) of positions ``[T, 2]``."""
    return np.diff(np.linalg.norm(np.diff(xy, axis=0), axis=1) / DT) / DT


def test_smoothing_removes_most_finite_difference_acceleration_noise() -> None:
    t = np.arange(91) * DT
    xy = np.column_stack([10.0 * t, np.zeros_like(t)]) + np.random.default_rng(7).normal(0.0, 0.1, (91, 2))
    logged_speed = np.r_[np.linalg.norm(np.diff(xy, axis=0), axis=1) / DT, 10.0]
    sxy, _, speed = smooth_track(xy, np.zeros(91), logged_speed, np.ones(91, bool), DT)
    before = np.percentile(np.abs(_fd_accel(xy)), 99)
    after = np.percentile(np.abs(np.diff(speed) / DT), 99)
    assert after < before / 5
    assert np.abs(sxy[:, 1]).max() < 0.1  # positions pulled towards the line


def test_smoothing_keeps_a_clean_circle_and_its_heading() -> None:
    radius, v = 20.0, 10.0
    angle = v / radius * np.arange(91) * DT
    xy = radius * np.column_stack([np.cos(angle), np.sin(angle)])
    heading = wrap_angle(angle + math.pi / 2)
    sxy, yaw, speed = smooth_track(xy, heading, np.full(91, v), np.ones(91, bool), DT)
    assert np.linalg.norm(sxy - xy, axis=1).max() < 0.05
    assert np.abs(np.angle(np.exp(1j * (yaw - heading)))).max() < 1e-6  # across the ±π wrap, too
    assert speed == pytest.approx(np.full(91, v), abs=0.2)


def test_smoothing_runs_separately_keeps_short_runs_and_reverse_headings() -> None:
    t = np.arange(20) * DT
    xy = np.column_stack([-5.0 * t, np.zeros_like(t)])  # driving west …
    heading = np.zeros(20)  # … facing east: reversing at 5 m/s
    valid = np.ones(20, bool)
    valid[[10, 17]] = False  # runs 0–9, 11–16 and a two-step run 18–19
    xy[11:17, 1] += 30.0  # a jump across the gap that smoothing must not blur
    logged = np.full(20, 4.0)
    sxy, yaw, speed = smooth_track(xy, heading, logged, valid, DT)
    assert yaw == pytest.approx(np.zeros(20))
    assert sxy[valid] == pytest.approx(xy[valid])  # straight lines are fitted exactly, run by run
    assert speed[:17][valid[:17]] == pytest.approx(np.full(16, 5.0))
    assert speed[18:] == pytest.approx([4.0, 4.0])


# --- figures --------------------------------------------------------------------------------------------


def test_render_writes_a_png(tmp_path: Path) -> None:
    scenes = [load_gpudrive_scene(write(tmp_path, straight_scene())), *load_gpudrive_dir([FIXTURES])]
    driven = scenes[0].traj[0, :, :2] + [0.0, 0.5]
    out = tmp_path / "figs" / "scenes.png"
    render_scenes(scenes, out, paths={(0, 0): driven}, title="GPUDrive scenes")
    assert out.stat().st_size > 1000 and out.read_bytes()[:8] == PNG_MAGIC


def test_a_folder_import_skips_scenes_with_nothing_to_control_and_says_which(tmp_path: Path) -> None:
    from tests.conftest import run_s2s

    folder = tmp_path / "scenes"
    folder.mkdir()
    write(folder, straight_scene(), "a.json")
    parked = straight_scene()
    parked["name"] = "parked"
    for obj in parked["objects"]:
        obj["position"] = [obj["position"][0]] * len(obj["position"])
    write(folder, parked, "b.json")
    root = tmp_path / "registry"
    done = run_s2s("--registry", str(root), "--json", "scenes", "import", str(folder), "--name", "mine")
    assert done.returncode == 0, done.stderr
    assert "skipped 1 of 2 scenes with nothing to control: parked" in done.stderr
    shown = json.loads(run_s2s("--registry", str(root), "registry", "show", "mine", "--json").stdout)
    assert shown["metrics"]["scenes"] == 1 and shown["metadata"]["skipped"] == ["parked"]
    alone = run_s2s("--registry", str(root), "scenes", "import", str(folder / "b.json"), "--name", "only")
    assert alone.returncode != 0 and "nothing to control" in alone.stderr
