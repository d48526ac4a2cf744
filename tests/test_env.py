"""The batched learned-dynamics env: torchrl's contract, collision / off-road / divergence, resets,
surface schedules, numerical faults."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st
from torchrl.envs.utils import check_env_specs

from s2s.core.geometry import boxes_overlap, segment_boxes
from s2s.core.policy.network import ActorCritic, PolicySpec
from s2s.core.rl.bank import SceneBank
from s2s.core.rl.env import EnvSettings, LearnedDynamicsEnv
from s2s.core.rl.evaluate import evaluate_in_env
from s2s.core.rl.surface import SurfaceSchedule
from s2s.core.scenes.scene import Scene
from s2s.core.scenes.sets import generate_set
from s2s.core.tracking.errors import RewardWeights
from s2s.core.tracking.observation import ObservationSpec
from tests.helpers.models import Kinematic

CPU = torch.device("cpu")


def straight_log(steps: int = 91, speed: float = 10.0, y: float = 0.0, x0: float = 0.0,
                 accel_from: int | None = None) -> np.ndarray:
    """``[T, 4]`` REFERENCE rows driving east along ``y``; optionally speeding up from a step on."""
    v = np.full(steps, speed)
    if accel_from is not None:
        v[accel_from:] += 3.0 * np.arange(1, steps - accel_from + 1) * 0.1
    x = x0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.1)])
    return np.stack([x, np.full(steps, y), np.zeros(steps), v], -1)


def scene(logs: list[np.ndarray], controlled: list[bool], edges: np.ndarray | None = None, name: str = "s") -> Scene:
    traj = np.stack(logs)
    return Scene(name, traj, np.ones(traj.shape[:2], bool), np.tile([4.5, 2.0], (len(logs), 1)),
                 np.array(controlled), np.zeros((0, 4)) if edges is None else edges)


def make_env(scenes: list[Scene], model=None, **rules) -> LearnedDynamicsEnv:  # noqa: ANN001
    bank = SceneBank.from_scenes(scenes, CPU)
    rules = {"worlds": len(scenes), "agents_per_world": bank.max_controlled, "sequential": True,
             "start_lateral_m": 0.0, "start_heading_rad": 0.0, **rules}
    obs = rules.pop("observation", ObservationSpec())
    surface = rules.pop("surface", SurfaceSchedule())
    return LearnedDynamicsEnv(model or Kinematic(), bank, EnvSettings(**rules), obs, surface)


def drive(env: LearnedDynamicsEnv, action: tuple[float, float], steps: int) -> list:
    """Step with a constant action; returns the step outputs."""
    td = env.reset()
    outs = []
    for _ in range(steps):
        td["action"] = torch.tensor(action).expand(env.rows, 2).clone()
        out, td = env.step_and_maybe_reset(td)
        outs.append(out["next"])
    return outs


def test_env_passes_torchrl_check_env_specs_on_generated_scenes() -> None:
    env = make_env(generate_set("mini-val", 6), sequential=False)
    check_env_specs(env)
    oracle = make_env(generate_set("mini-val", 3), observation=ObservationSpec("speed", 10, True),
                      surface=SurfaceSchedule("mixed"), sequential=False)
    check_env_specs(oracle)
    assert oracle.observation_spec["ego"].shape[-1] == 6  # speed, length, width, last τ and δ, surface


def test_following_the_log_exactly_succeeds_when_the_scene_ends() -> None:
    env = make_env([scene([straight_log()], [True])])
    outs = drive(env, (0.0, 0.0), 80)
    ended = next(i for i, o in enumerate(outs) if o["done"].any())
    end = outs[ended]
    assert ended == 79  # steps 10 → 90: the whole scene
    assert bool(end["truncated"][0]) and not bool(end["terminated"][0])
    record = env.pop_finished()
    assert record["success"].tolist() == [1.0] and record["cross_track"][0] < 1e-3
    # The whole reference's progress, every error zero: a return of exactly 1.
    assert sum(float(o["reward"][0]) for o in outs[:ended + 1]) == pytest.approx(1.0, abs=0.01)


def test_the_optional_goal_bonus_is_paid_on_success() -> None:
    env = make_env([scene([straight_log()], [True])], reward=RewardWeights(goal=1.0))
    outs = drive(env, (0.0, 0.0), 80)
    assert sum(float(o["reward"][0]) for o in outs) == pytest.approx(2.0, abs=0.01)


def test_a_car_slightly_behind_its_log_is_truncated_at_the_scene_end() -> None:
    env = make_env([scene([straight_log(accel_from=70)], [True])])  # ends ~6 m behind, 0.4 s
    outs = drive(env, (0.0, 0.0), 80)
    end = next(o for o in outs if o["done"].any())
    assert bool(end["truncated"][0]) and not bool(end["terminated"][0])
    assert env.pop_finished()["timeout"].tolist() == [1.0]


def test_a_car_that_stops_while_its_log_drives_on_diverges() -> None:
    env = make_env([scene([straight_log()], [True])])
    outs = drive(env, (-1.0, 0.0), 80)
    ended = next(i for i, o in enumerate(outs) if o["done"].any())
    assert bool(outs[ended]["terminated"][0]) and ended < 40  # 20 m (2 s at 10 m/s) behind after ~3.2 s
    assert env.pop_finished()["diverged"].tolist() == [1.0]


def test_steering_into_a_road_edge_ends_off_road() -> None:
    edge = np.array([[-50.0, 2.6, 1000.0, 2.6]])  # a wall 2.6 m left of the lane centre
    env = make_env([scene([straight_log()], [True], edge)])
    outs = drive(env, (0.0, 0.5), 40)
    end = next(o for o in outs if o["done"].any())
    assert bool(end["terminated"][0]) and float(end["reward"][0]) < -0.5
    record = env.pop_finished()
    assert record["off_road"].tolist() == [1.0] and record["diverged"].tolist() == [0.0]


def test_the_off_road_test_finds_exactly_the_walls_a_box_by_box_test_finds() -> None:
    """The env tests only walls near the car, built when a row gets its vehicle; a car moved anywhere within
    6 m of its log and turned at random is off the road exactly when its box overlaps any of its walls —
    also after some worlds restarted on other scenes."""
    env = make_env(generate_set("train", 8), sequential=False)
    env.reset()
    restarted = torch.tensor([0, 2, 5])
    before = env.scene[restarted].clone()
    env._start_worlds(restarted)
    assert not torch.equal(env.scene[restarted], before)
    g = torch.Generator().manual_seed(0)
    state = env.state.clone()
    state[:, :2] += (torch.rand(env.rows, 2, generator=g) - 0.5) * 12.0
    state[:, 2] = (torch.rand(env.rows, generator=g) - 0.5) * 2 * math.pi
    b, a = env.scene[env.row_world], env.agent
    car = env._boxes(state[:, None, :2], state[:, None, 2], env._row_size()[:, None])
    every_wall = boxes_overlap(car, segment_boxes(env.bank.edges[b, a], env.settings.edge_half_thickness)).any(-1)
    assert 0 < int(every_wall.sum()) < env.rows
    assert torch.equal(env._off_road(state), every_wall)


def test_driving_off_the_log_without_walls_diverges() -> None:
    env = make_env([scene([straight_log()], [True])])
    drive(env, (0.0, 0.5), 40)
    assert env.pop_finished()["diverged"].tolist() == [1.0]


def test_a_logged_car_parked_on_the_path_is_a_collision() -> None:
    parked = straight_log(speed=0.0, x0=60.0)
    env = make_env([scene([straight_log(), parked], [True, False])])
    drive(env, (0.0, 0.0), 60)
    record = env.pop_finished()
    assert record["collision"].tolist() == [1.0]


def test_controlled_cars_of_one_scene_move_together_and_see_each_other() -> None:
    # Two controlled cars in adjacent lanes: steering the right one left makes them collide.
    env = make_env([scene([straight_log(y=0.0), straight_log(y=3.5)], [True, True])])
    td = env.reset()
    for _ in range(30):
        td["action"] = torch.tensor([[0.0, 0.3], [0.0, 0.0]])
        out, td = env.step_and_maybe_reset(td)
        if out["next", "done"].any():
            break
    record = env.pop_finished()
    assert record["collision"].sum() >= 1.0


def test_finished_rows_park_until_their_world_ends_while_others_drive_on() -> None:
    scenes = [scene([straight_log()], [True], np.array([[-50.0, 2.6, 1000.0, 2.6]]), "wall"),
              scene([straight_log()], [True], name="free")]
    env = make_env(scenes, sequential=False)
    td = env.reset()
    env.scene[:] = torch.tensor([0, 1])  # deterministic: world 0 has the wall
    env._seed_rows(torch.arange(2))
    td = env._observation()
    seen_parked = False
    for _ in range(40):
        td["action"] = torch.tensor([[0.0, 0.5], [0.0, 0.0]])
        out, td = env.step_and_maybe_reset(td)
        if not bool(td["active"][0]):
            seen_parked = True
            assert bool(td["active"][1]), "the other world kept driving"
    assert seen_parked or env.pop_finished()["off_road"].sum() >= 1


def test_a_model_that_returns_nan_terminates_those_rows_and_is_counted() -> None:
    env = make_env([scene([straight_log()], [True]), scene([straight_log()], [True])], model=Kinematic(nan_rows=[0]))
    outs = drive(env, (0.0, 0.0), 80)
    assert all(torch.isfinite(o["ego"]).all() and torch.isfinite(o["waypoints"]).all() for o in outs)
    assert all(torch.isfinite(o["reward"]).all() for o in outs)
    record = env.pop_finished()
    assert record["fault"].sum() == 1.0 and record["success"].sum() == 1.0


def test_ice_from_three_seconds_switches_the_label_at_step_30() -> None:
    env = make_env([scene([straight_log()], [True])], surface=SurfaceSchedule("ice-from-3s"),
                   observation=ObservationSpec(oracle_label=True))
    td = env.reset()
    labels = []
    for _ in range(25):
        labels.append(float(td["ego"][0, -1]))
        td["action"] = torch.zeros(1, 2)
        _, td = env.step_and_maybe_reset(td)
    # Control starts at step 10 (t = 1 s): labels 0 for steps 10–29, 1 from step 30.
    assert labels[:20] == [0.0] * 20 and labels[20:] == [1.0] * 5


def test_training_starts_beside_the_log_within_the_seeded_ranges() -> None:
    scenes = [scene([straight_log(y=10.0 * k)], [True], name=f"s{k}") for k in range(64)]
    starts = []
    for seed in (0, 0, 1):
        env = make_env(scenes, start_lateral_m=0.5, start_heading_rad=0.03)
        env.set_seed(seed)
        td = env.reset()
        starts.append(env.state.clone())
    lateral = starts[0][:, 1] - 10.0 * torch.arange(64)
    assert lateral.abs().max() <= 0.5 and lateral.std() > 0.2  # spread over the range, not a constant
    assert starts[0][:, 2].abs().max() <= 0.03 and starts[0][:, 2].std() > 0.01
    assert torch.equal(starts[0], starts[1]) and not torch.equal(starts[0], starts[2])
    assert torch.allclose(td["waypoints"][:, 0, 1], -(starts[2][:, 1] - 10.0 * torch.arange(64)), atol=0.05)


def test_evaluation_starts_every_vehicle_on_its_log_whatever_the_training_offsets() -> None:
    scenes = generate_set("mini-val", 4)
    bank = SceneBank.from_scenes(scenes, CPU)
    net = ActorCritic(PolicySpec(ObservationSpec().ego_dim))
    runs = [evaluate_in_env(net, Kinematic(), bank, EnvSettings(start_lateral_m=lateral, start_heading_rad=turn),
                            ObservationSpec(), SurfaceSchedule(), CPU) for lateral, turn in ((0.0, 0.0), (0.5, 0.03))]
    assert all(torch.equal(runs[0][k], runs[1][k]) for k in runs[0])


def test_the_policy_sees_its_previous_command_the_one_the_env_applied() -> None:
    env = make_env([scene([straight_log()], [True])], observation=ObservationSpec())
    td = env.reset()
    assert env.obs_spec.ego_layout.names[-2:] == ("last_tau", "last_delta")
    assert td["ego"][0, -2:].tolist() == [0.0, 0.0]  # a straight log at constant speed implies no command
    for command in ([0.4, -0.2], [1.5, 0.3]):
        speed = torch.linalg.vector_norm(env.state[:, 3:5], dim=-1)
        td["action"] = torch.tensor([command])
        _, td = env.step_and_maybe_reset(td)
        applied = env.envelope.command(torch.tensor([command]), speed)[0]  # clamped, steering scaled at 10 m/s
        assert applied[0] == min(command[0], 1.0) and 0 < abs(applied[1]) < abs(command[1])
        assert torch.allclose(td["ego"][0, -2:], applied)


def test_the_steering_envelope_narrows_full_lock_at_speed_and_the_policy_sees_what_was_applied() -> None:
    """At 30 m/s a full-lock action commands the angle of 2 g kinematic lateral acceleration; at 5 m/s full lock."""
    for speed, expected in ((30.0, math.atan(2 * 9.81 * 2.7 / 900) / 0.6), (5.0, 1.0)):
        env = make_env([scene([straight_log(speed=speed)], [True])], steering_g=2.0)
        td = env.reset()
        td["action"] = torch.tensor([[0.0, 1.0]])
        _, td = env.step_and_maybe_reset(td)
        assert float(td["ego"][0, -1]) == pytest.approx(expected, rel=1e-4)
        assert float(env.history[0, -1, -1]) == pytest.approx(expected, rel=1e-4)  # the model got it too


def test_mixed_schedule_switches_both_ways_at_its_mean_rates() -> None:
    schedule = SurfaceSchedule("mixed", ice_start=0.3, mean_asphalt_s=4.0, mean_ice_s=3.0)
    gen = torch.Generator().manual_seed(0)
    surface = schedule.initial(torch.zeros(20000), gen)
    assert abs(float(surface.float().mean()) - 0.3) < 0.02
    ice_share = []
    for _ in range(200):
        surface = schedule.advance(surface, torch.zeros(20000), 0.1, gen)
        ice_share.append(float(surface.float().mean()))
    assert abs(np.mean(ice_share[100:]) - 3.0 / 7.0) < 0.02  # stationary share mean_ice / (sum)


@pytest.mark.parametrize(("gap", "overlap"), [(4.4, True), (4.6, False), (-4.4, True)])
def test_boxes_along_a_line_overlap_exactly_when_they_touch(gap: float, overlap: bool) -> None:
    a = (torch.tensor(0.0), torch.tensor(0.0), torch.tensor(1.0), torch.tensor(0.0), 2.25, 1.0)
    b = (torch.tensor(gap), torch.tensor(0.0), torch.tensor(1.0), torch.tensor(0.0), 2.25, 1.0)
    assert bool(boxes_overlap(a, b)) is overlap


def test_a_rotated_box_is_tested_on_its_own_axes() -> None:
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    a = (np.array(0.0), 0.0, 1.0, 0.0, 1.0, 1.0)
    assert boxes_overlap(a, (np.array(2.3), 0.0, c, s, 1.0, 1.0))  # corner reaches 1 + √2 ≈ 2.41
    assert not boxes_overlap(a, (np.array(2.5), 0.0, c, s, 1.0, 1.0))


def _corners(x: float, y: float, yaw: float, hl: float, hw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def _brute_overlap(a: tuple, b: tuple) -> bool:
    """Convex polygons overlap iff no edge normal of either separates them (checked on the corners)."""
    pa, pb = _corners(*a), _corners(*b)
    for poly in (pa, pb):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            normal = np.array([-edge[1], edge[0]])
            if (pa @ normal).max() < (pb @ normal).min() - 1e-9 or (pb @ normal).max() < (pa @ normal).min() - 1e-9:
                return False
    return True


box = st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-math.pi, math.pi), st.floats(0.2, 4),
                st.floats(0.2, 2))


@settings(max_examples=300, deadline=None)
@given(box, box)
def test_separating_axis_test_agrees_with_a_polygon_check(a: tuple, b: tuple) -> None:
    as_args = lambda q: (np.array(q[0]), q[1], math.cos(q[2]), math.sin(q[2]), q[3], q[4])  # noqa: E731
    expected = _brute_overlap(a, b)
    got = bool(boxes_overlap(as_args(a), as_args(b)))
    if got != expected:  # only a touching pair may differ by rounding
        assert abs(_gap(a, b)) < 1e-6
    assert bool(boxes_overlap(as_args(b), as_args(a))) == got


def _gap(a: tuple, b: tuple) -> float:
    pa, pb = _corners(*a), _corners(*b)
    gaps = []
    for poly in (pa, pb):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            n = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
            gaps.append(max((pb @ n).min() - (pa @ n).max(), (pa @ n).min() - (pb @ n).max()))
    return max(gaps)


def test_waypoints_past_the_end_of_a_log_keep_its_last_speed_and_heading() -> None:
    from s2s.core.rl.bank import LOOKAHEAD_PAD

    scene = generate_set("mini-val", 1)[0]
    bank = SceneBank.from_scenes([scene], torch.device("cpu"))
    agent = int(np.flatnonzero(scene.controlled)[0])
    last = scene.traj[agent, -1]
    extension = bank.traj[0, agent, scene.steps:].numpy()
    assert len(extension) == LOOKAHEAD_PAD and not bank.valid[0, agent, scene.steps:].any()
    step = np.linalg.norm(np.diff(np.vstack([last[:2], extension[:, :2]]), axis=0), axis=1)
    assert np.allclose(step, last[3] * scene.dt, atol=1e-4)
    assert np.allclose(extension[:, 2], last[2]) and np.allclose(extension[:, 3], last[3])
