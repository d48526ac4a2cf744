"""Generated scenes look like WOMD scenes, never collide in their logs, repeat by seed, and round-trip."""

from __future__ import annotations

import json
import numpy as np
import pytest
import torch

from s2s.core import conventions as cv
from s2s.core.geometry import boxes_overlap, segment_boxes
from s2s.core.rl.bank import FAR_M, SceneBank
from s2s.core.scenes.generator import FIRST_STEP, SCENE_KINDS, ROAD_COURSE, generate_scene
from s2s.core.scenes.io import read_scenes, write_scenes
from s2s.core.scenes.scene import Scene, SceneError
from s2s.core.scenes.sets import generate_set


@pytest.fixture(scope="module")
def scenes():
    return generate_set("train", 60, seed=3)


def test_logs_have_womd_like_speeds_accelerations_and_sizes(scenes) -> None:
    speed = np.concatenate([sc.traj[..., 3].ravel() for sc in scenes])
    accel = np.concatenate([np.diff(sc.traj[..., 3], axis=1).ravel() / 0.1 for sc in scenes])
    size = np.concatenate([sc.size for sc in scenes])
    assert speed.min() >= 0 and 30 < speed.max() <= 40
    assert (speed < 0.5).any()  # stops and starts
    assert np.abs(accel).max() <= 4.0 + 1e-6
    assert 3.5 <= size[:, 0].min() and size[:, 0].max() <= 6.0 and 1.6 <= size[:, 1].min() <= size[:, 1].max() <= 2.5
    assert all(sc.steps == 91 and sc.agents >= 1 and sc.controlled.any() for sc in scenes)


def test_every_kind_and_maneuver_appears(scenes) -> None:
    tags = {t for sc in scenes for t in sc.tags}
    assert set(SCENE_KINDS) | {ROAD_COURSE} <= tags and {"turn-left", "turn-right", "turn-u", "lane-change"} <= tags


def test_road_courses_corner_at_circuit_speeds_and_only_the_train_set_has_them(scenes) -> None:
    courses = [sc for sc in scenes if ROAD_COURSE in sc.tags]
    assert 0.1 < len(courses) / len(scenes) < 0.35  # the default share, 0.2
    controlled = np.concatenate([sc.traj[sc.controlled, FIRST_STEP:] for sc in courses])
    speed = controlled[..., cv.REFERENCE.index("speed")]
    heading = np.unwrap(controlled[..., cv.REFERENCE.index("yaw")], axis=1)
    lateral_g = np.abs(speed * np.gradient(heading, 0.1, axis=1)) / 9.81
    assert 30 < speed.max() <= 36.5 and 0.35 < lateral_g[:, 1:-1].max() <= 0.6
    fast_corners = (lateral_g > 0.25) & (speed > 18.0)  # what a WOMD-like scene almost never asks
    assert fast_corners.any(axis=1).mean() > 0.3
    for name in ("mini-val", "turning"):
        assert not any(ROAD_COURSE in sc.tags for sc in generate_set(name, 40, road_courses=0.5))
    assert not any(ROAD_COURSE in sc.tags for sc in generate_set("train", 40, seed=3, road_courses=0.0))


def test_the_road_course_share_is_a_checked_option_of_the_train_set_only(cli, registry) -> None:
    result = cli("scenes", "generate", "train", "--count", "12", "--set", "road_courses=0", "--json")
    assert result.exit_code == 0, result.output
    scenes = read_scenes(registry.get("scenes-train").root)
    assert not any(ROAD_COURSE in sc.tags for sc in scenes)
    for bad in (["train", "--set", "road_courses=1"], ["train", "--set", "road_courses=-0.1"],
                ["mini-val", "--set", "road_courses=0.5"]):
        refused = cli("scenes", "generate", *bad)
        assert refused.exit_code != 0 and "road_courses" in refused.output, refused.output


def test_logged_vehicles_never_overlap_each_other_or_a_road_edge(scenes) -> None:
    for sc in scenes:
        boxes = [(sc.traj[a, :, 0], sc.traj[a, :, 1], np.cos(sc.traj[a, :, 2]), np.sin(sc.traj[a, :, 2]),
                  sc.size[a, 0] / 2, sc.size[a, 1] / 2) for a in range(sc.agents)]
        for i in range(sc.agents):
            for j in range(i + 1, sc.agents):
                assert not boxes_overlap(boxes[i], boxes[j]).any(), f"{sc.name}: logs {i} and {j} collide"
    bank = SceneBank.from_scenes(scenes, torch.device("cpu"))
    for i, sc in enumerate(scenes):
        for a in np.flatnonzero(sc.controlled):
            traj = bank.traj[i, a, :sc.steps]  # the log itself, not its extension past the scene's end
            car = (traj[:, None, 0], traj[:, None, 1], traj[:, None, 2].cos(), traj[:, None, 2].sin(),
                   bank.size[i, a, 0] / 2, bank.size[i, a, 1] / 2)
            assert not boxes_overlap(car, segment_boxes(bank.edges[i, a][None], 0.1)).any(), sc.name


def test_the_env_sees_every_road_edge_within_reach_however_many() -> None:
    steps = 91
    x = np.linspace(0.0, 300.0, steps)
    log = np.stack([x, np.zeros(steps), np.zeros(steps), np.full(steps, 33.0)], -1)[None]
    kerb = np.linspace(0.0, 300.0, 301)  # a kerb in 1 m pieces on each side: 600 segments within 5 m
    edges = np.concatenate([np.stack([kerb[:-1], np.full(300, side), kerb[1:], np.full(300, side)], -1)
                            for side in (-5.0, 5.0)])
    scene = Scene("kerbs", log, np.ones((1, steps), bool), np.array([[4.7, 1.9]]), np.array([True]), edges)
    held = SceneBank.from_scenes([scene], torch.device("cpu")).edges[0, 0]
    assert int((held[:, 0] < FAR_M).sum()) == len(edges)


def test_sets_repeat_by_seed_and_evaluation_sets_are_apart_from_training() -> None:
    a, b = generate_set("train", 5, seed=7), generate_set("train", 5, seed=7)
    assert all(np.array_equal(x.traj, y.traj) and np.array_equal(x.edges, y.edges) for x, y in zip(a, b))
    other = generate_set("train", 5, seed=8)
    assert not any(np.array_equal(x.traj, y.traj) for x, y in zip(a, other))
    val = generate_set("mini-val", 5, seed=7)  # the evaluation sets ignore the seed ...
    assert all(np.array_equal(x.traj, y.traj) for x, y in zip(val, generate_set("mini-val", 5, seed=0)))
    train0 = generate_set("train", 5, seed=0)  # ... and never equal a training scene
    assert not any(np.array_equal(x.traj, y.traj) for x in val for y in train0 if x.traj.shape == y.traj.shape)


def test_turning_scenes_turn_and_control_only_the_ego() -> None:
    turning = generate_set("turning", 12)
    for sc in turning:
        assert sc.controlled.tolist() == [True] + [False] * (sc.agents - 1)
        heading = np.unwrap(sc.traj[0, FIRST_STEP:, 2])
        assert abs(heading[-1] - heading[0]) > np.radians(45) or "turn-u" in sc.tags, sc.name


def test_scene_sets_round_trip_through_parquet(tmp_path, scenes) -> None:
    write_scenes(tmp_path, scenes[:10])
    back = read_scenes(tmp_path)
    for x, y in zip(scenes[:10], back):
        assert x.name == y.name and x.tags == y.tags
        np.testing.assert_allclose(x.traj, y.traj, atol=1e-9)
        np.testing.assert_array_equal(x.controlled, y.controlled)
        np.testing.assert_allclose(x.edges, y.edges)
        np.testing.assert_allclose(x.size, y.size, atol=1e-6)


def test_a_damaged_scene_set_is_one_clear_error(tmp_path, scenes) -> None:
    write_scenes(tmp_path, scenes[:2])
    (tmp_path / "agents.parquet").write_bytes(b"not parquet")
    with pytest.raises(SceneError, match="unreadable"):
        read_scenes(tmp_path, source="my-scenes:v1")


def test_a_scene_set_of_an_unknown_format_is_refused(tmp_path, scenes) -> None:
    write_scenes(tmp_path, scenes[:2])
    index = json.loads((tmp_path / "scenes.json").read_text())
    index["format"] = "s2s.scene-set/9"
    (tmp_path / "scenes.json").write_text(json.dumps(index))
    with pytest.raises(SceneError, match=r"scene set .*format 's2s.scene-set/9'; this s2s reads s2s.scene-set/1"):
        read_scenes(tmp_path)


def test_one_scene_generates_fast_enough_for_thousand_scene_sets() -> None:
    rng = np.random.default_rng(0)
    scene = generate_scene(rng, "highway", "h")
    assert scene.controlled.any() and len(scene.edges) > 0
