"""``s2s deploy``: the lap loop on the PyBullet car, ice on the surface map, and the published evaluation."""

from __future__ import annotations

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from torch import nn

from s2s.core import conventions as cv
from s2s.core.data.mcap_log import read_log
from s2s.core.policy.bundle import Policy
from s2s.core.sim import PyBulletCar, SurfaceTypes
from s2s.core.track.ice import IcePatchConfig, ice_sites
from s2s.core.track.io import save_track
from s2s.core.track.speed import SpeedProfileConfig, speed_profile
from s2s.core.tracking.observation import ObservationSpec
from s2s.core.transfer.ice import ice_surface_map
from s2s.core.tracking.actuation import SteeringEnvelope
from s2s.core.transfer.diagnose import diagnose
from s2s.core.transfer.lap import LapLimits, PolicyController, Start, run_lap
from s2s.core.rl.env import EnvSettings
from s2s.core.transfer.reference import PROJECTION, LapReference, Pace, ReferenceClock
from tests.helpers.models import publish_model, publish_policy
from tests.test_track import oval


class Pursuit(nn.Module):
    """Pure pursuit on the policy's own observation: steer towards the waypoint 0.5 s ahead, match its speed.

    It completes a lap only if the observation is what it claims (waypoints in the ego body frame)."""

    def act(self, ego: torch.Tensor, waypoints: torch.Tensor) -> torch.Tensor:
        dx, dy = waypoints[:, 4, 0], waypoints[:, 4, 1]
        curvature = 2 * dy / (dx**2 + dy**2).clamp_min(1.0)
        steer = torch.atan(2.7 * curvature) / 0.6
        throttle = 0.3 * waypoints[:, 0, 3]
        return torch.stack([throttle, steer], -1).clamp(-1, 1)


class FullLock(nn.Module):
    def act(self, ego: torch.Tensor, waypoints: torch.Tensor) -> torch.Tensor:
        return torch.tensor([[0.5, 1.0]]).expand(len(ego), 2)


def _policy(net: nn.Module) -> PolicyController:
    return PolicyController(Policy(net, ObservationSpec(), 0.1, {}), (4.7, 1.82))


def _reference() -> LapReference:
    track = oval()
    return LapReference(track, speed_profile(track, SpeedProfileConfig()))


def _drive(net: nn.Module, reference: LapReference, speed: float):  # noqa: ANN202
    """One lap attempt of ``net`` (as a policy) from the start line at ``speed`` (m/s)."""
    sim = PyBulletCar()
    try:
        return run_lap(sim, _policy(net), reference, Start(0.0, 0.0, 0.0, speed), LapLimits(), PROJECTION)
    finally:
        sim.close()


def _state_at(speed: float):  # noqa: ANN202
    """The car's state just after a reset at ``speed`` (m/s), heading east."""
    sim = PyBulletCar()
    try:
        return sim.reset(0.0, 0.0, 0.0, speed)
    finally:
        sim.close()


def test_a_pursuit_controller_fed_the_policy_observation_completes_the_lap() -> None:
    reference = _reference()
    result = _drive(Pursuit(), reference, 12.0)
    assert result.outcome == "lap" and result.progress_m == pytest.approx(reference.track.length)
    cte = np.array(result.trace["cte_m"])
    assert cte.mean() < 0.5 and cte.max() < 2.0
    assert abs(result.duration_s - reference.lap_time) < 0.25 * reference.lap_time


class Recorder(nn.Module):
    """Steers 0.25 more each call and keeps every ego observation it is given."""

    def __init__(self):
        super().__init__()
        self.egos: list[torch.Tensor] = []

    def act(self, ego: torch.Tensor, waypoints: torch.Tensor) -> torch.Tensor:
        self.egos.append(ego.clone())
        return torch.tensor([[0.5, 0.25 * len(self.egos)]])


def test_a_deployed_policy_sees_its_previous_command_and_a_new_run_forgets_it() -> None:
    recorder = Recorder()
    controller = PolicyController(Policy(recorder, ObservationSpec(), 0.1, {}), (4.7, 1.82))
    state = _state_at(10.0)
    ref = np.zeros((10, 4))
    for _ in range(3):
        controller.act(state, ref, 0.0)
    controller.reset()
    controller.act(state, ref, 0.0)
    last = [ego[0, -2:].tolist() for ego in recorder.egos]
    assert last == [[0.0, 0.0], [0.5, 0.25], [0.5, 0.5], [0.0, 0.0]]


def test_a_deployment_applies_the_steering_envelope_its_bundle_records() -> None:
    envelope = SteeringEnvelope(lateral_g=2.0)
    state = _state_at(30.0)
    commands = []
    for info in ({}, {"steering": envelope.to_dict()}):
        controller = PolicyController(Policy(FullLock(), ObservationSpec(), 0.1, info), (4.7, 1.82))
        commands.append(controller.act(state, np.zeros((10, 4)), 0.0)[1])
    assert commands[0] == 1.0  # a bundle from before the envelope: full lock
    limit = float(envelope.limit(torch.tensor([state.speed])))
    assert commands[1] == pytest.approx(limit, rel=1e-5) and limit < 0.2


def test_scheduled_waypoints_run_ahead_of_a_slow_car_only_as_far_as_its_training_allowed() -> None:
    track = oval()
    reference = LapReference(track, np.full(len(track.xy), 20.0))  # 20 m/s all round
    clock = ReferenceClock(reference, 0.0, 0.1, Pace(max_lag_s=2.0, min_lag_m=10.0))
    for _ in range(10):  # the car stands at the line; the reference drives on, 1 s in all
        clock.advance(0.0)
    assert clock.lag(0.0) == pytest.approx(20.0, abs=1e-6)
    for _ in range(100):
        clock.advance(0.0)
    assert clock.lag(0.0) == pytest.approx(40.0, abs=1e-6)  # it waits 2 s of reference driving ahead
    clock.advance(25.0)  # the car gains 25 m in one step, the reference its own 2 m
    assert clock.lag(25.0) == pytest.approx(40.0 + 2.0 - 25.0, abs=1e-6)


def test_projected_waypoints_start_where_the_car_is_and_a_policy_keeps_its_trained_pace() -> None:
    clock = ReferenceClock(_reference(), 0.0, 0.1, None)
    clock.advance(12.5)
    assert clock.s == 12.5 and clock.lag(12.5) == 0.0
    controller = PolicyController(Policy(Pursuit(), ObservationSpec(), 0.1, {"env": {"max_lag_s": 3.0}}), (4.7, 1.82))
    assert controller.pace == Pace(max_lag_s=3.0, min_lag_m=EnvSettings().min_lag_m)


def test_a_car_driving_the_reference_on_schedule_never_lags_it() -> None:
    reference = _reference()
    clock, car_s = ReferenceClock(reference, 0.0, 0.1, Pace(2.0, 10.0)), 0.0
    for _ in range(300):  # 30 s, more than a lap of the oval
        car_s = float(reference.s_after(car_s, np.array([0.1]))[0])
        clock.advance(car_s)
        assert abs(clock.lag(car_s)) < 1e-6


@pytest.mark.parametrize("stall_s, speed, expected", [
    (10.0, 0.1, "stalled"), (10.0, 10.0, None),  # 1 m or 100 m in the window
    (0.04, 0.1, "stalled"),  # a window shorter than a control step is one step, not none
    (0.0, 0.0, None),  # 0 turns the check off
])
def test_a_run_is_stalled_only_when_it_stops_within_the_window(stall_s: float, speed: float, expected) -> None:
    from s2s.core.transfer.lap import _stalled

    s_m = [speed * 0.1 * k for k in range(120)]  # arc length at 10 Hz
    assert _stalled(s_m, math.ceil(stall_s / 0.1), 5.0) == expected


def test_full_lock_at_speed_loses_control_before_the_lap_ends() -> None:
    reference = _reference()
    result = _drive(FullLock(), reference, 14.0)
    assert result.outcome in ("spin", "off_road")
    assert result.progress_m < 0.2 * reference.track.length


class Brake(nn.Module):
    def act(self, ego: torch.Tensor, waypoints: torch.Tensor) -> torch.Tensor:
        return torch.tensor([[-1.0, 0.0]]).expand(len(ego), 2)


def test_a_car_that_stops_is_stalled_long_before_the_timeout() -> None:
    reference = _reference()
    result = _drive(Brake(), reference, 14.0)
    assert result.outcome == "stalled" and result.duration_s < 15.0 < LapLimits().time_factor * reference.lap_time
    loss = diagnose([result], [0.0], [reference.track.length], reference.track, [], 10.0)[0]
    assert loss.onset.speed_mps > 5.0 > loss.loss.speed_mps  # the trouble began where it slowed, not where it stood


def test_ice_patches_lower_grip_with_graded_entry_and_exit_zones() -> None:
    track, cfg = oval(straight=200.0), IcePatchConfig(length_m=20.0, zone_m=9.0, zone_steps=3)
    site = ice_sites(track, 1, cfg)[0]
    surface = ice_surface_map(track, [site], cfg, SurfaceTypes())
    at = lambda s: surface.grip_at(*track.position(s))  # noqa: E731
    label, grip = at((site.s0 + site.s1) / 2)
    assert label == cv.ICE and grip.mu == pytest.approx(cv.ICE_MU)
    zone = [at(site.s0 - cfg.zone_m + 1.5 + 3.0 * k)[1].mu for k in range(3)]
    assert zone == pytest.approx([0.825, 0.65, 0.475])  # asphalt 1.0 → ice 0.3 in three steps
    assert at(site.s1 + cfg.zone_m + 5.0) == (cv.ASPHALT, SurfaceTypes().asphalt)


@pytest.fixture(scope="module")
def deployed(tmp_path_factory):
    """An (untrained) policy deployed twice round the oval with one ice patch, through the CLI."""
    from typer.testing import CliRunner

    from s2s.cli.app import app
    from s2s.core.registry import Registry

    root = tmp_path_factory.mktemp("deploy")
    reg = Registry(root / "registry")
    policy = publish_policy(reg, publish_model(reg, "bicycle"))
    save_track(oval(), root / "oval.json")
    result = CliRunner().invoke(app, ["--registry", str(reg.root), "--json", "deploy", "--policy", policy.ref,
                                      "--track", str(root / "oval.json"), "--ice-patches", "1", "--runs", "2"],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return reg, json.loads(result.stdout), root, policy.ref


def test_deploy_publishes_every_metric_with_its_spread(deployed) -> None:
    reg, summary, *_ = deployed
    version = reg.get(summary["ref"], kind="evaluation")
    assert {f.path for f in version.files} == {"deployment.json", "runs.parquet", "trace.parquet", "track.json",
                                                "deploy.mcap", "paths.png", "diagnostics.json", "loss.png"}
    for metric in ("cte_m", "pte_m", "he_rad", "ste_mps", "steer_d1", "latency_ms", "distance_pct"):
        assert np.isfinite(version.metrics[metric]) and f"{metric}_std" in version.metrics
    assert version.metrics["runs"] == 2 and version.metadata["ice_patches"] == 1
    assert version.metadata["backend"] == "pybullet" and version.metadata["track"] == "oval"
    runs = pq.read_table(version.path("runs.parquet")).to_pylist()
    trace = pq.read_table(version.path("trace.parquet"))
    assert [r["run"] for r in runs] == [0, 1] and runs[0]["start_s_m"] != runs[1]["start_s_m"]
    assert trace.num_rows == sum(1 for _ in trace.column("run")) and set(trace.column("run").to_pylist()) == {0, 1}
    assert version.path("paths.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_deployment_carries_its_contract_and_the_policy_traits_the_report_selects_on(deployed) -> None:
    from s2s.core.artifacts import DeploymentMeta, PolicyMeta

    reg, summary, _, policy_ref = deployed
    version = reg.get(summary["ref"], kind="evaluation")
    assert DeploymentMeta.of(version) == DeploymentMeta(backend="pybullet", controller="policy", track="oval",
                                                        ice_patches=1, speed_scale=1.0, reference="race-envelope",
                                                        ice_mu=cv.ICE_MU)
    traits = PolicyMeta.of(reg.get(policy_ref)).traits()
    assert {k: version.metadata[k] for k in traits} == traits and version.metadata["policy"] == policy_ref


def test_the_deploy_log_opens_with_the_track_the_ice_and_every_step(deployed) -> None:
    reg, summary, *_ = deployed
    version = reg.get(summary["ref"])
    topics: dict[str, int] = {}
    for topic, _, _ in read_log(version.path("deploy.mcap")):
        topics[topic] = topics.get(topic, 0) + 1
    steps = pq.read_table(version.path("trace.parquet")).num_rows
    assert topics["/deploy/step"] == steps and topics["/vehicle/state"] == 20 * steps
    assert topics["/track"] == 1 and topics["/surface"] == 1 and topics["/episode"] == 4


def _strict(text: str):  # noqa: ANN202
    """JSON as an independent reader takes it: NaN and Infinity are not JSON."""
    def refuse(constant: str) -> None:
        raise ValueError(f"{constant} is not JSON")
    return json.loads(text, parse_constant=refuse)


def test_every_file_of_a_deployment_is_read_unchanged_by_outside_readers(deployed) -> None:
    import duckdb

    reg, summary, *_ = deployed
    version = reg.get(summary["ref"])
    for entry in version.files:
        if entry.path.endswith(".json"):
            _strict(version.path(entry.path).read_text())
    from mcap.reader import make_reader

    with open(version.path("deploy.mcap"), "rb") as fh:
        raw = [message.data for _, _, message in make_reader(fh).iter_messages()]
    for data in raw:
        _strict(data.decode("utf-8"))
    assert len(raw) > 100
    runs, trace = (str(version.path(f)) for f in ("runs.parquet", "trace.parquet"))
    lap_nulls, lap_nans = duckdb.sql(f"SELECT count(*) FILTER (lap_time_s IS NULL), "
                                     f"count(*) FILTER (isnan(lap_time_s)) FROM '{runs}'").fetchall()[0]
    assert lap_nans == 0 and lap_nulls == sum(1 for r in pq.read_table(runs).to_pylist() if not r["lap_completed"])
    run_types = {pq.read_schema(path).field("run").type for path in (runs, trace)}
    assert run_types == {pq.read_schema(trace).field("run").type} and str(run_types.pop()) == "int32"


def test_deploy_is_repeatable_for_a_seed(deployed) -> None:
    from typer.testing import CliRunner

    from s2s.cli.app import app

    reg, summary, root, policy = deployed
    again = CliRunner().invoke(app, ["--registry", str(reg.root), "--json", "deploy", "--policy",
                                     policy, "--track", str(root / "oval.json"),
                                     "--ice-patches", "1", "--runs", "2", "--name", "again"], catch_exceptions=False)
    assert again.exit_code == 0
    first = pq.read_table(reg.get(summary["ref"]).path("trace.parquet")).drop(["latency_ms"])
    second = pq.read_table(reg.get("again").path("trace.parquet")).drop(["latency_ms"])
    assert first.equals(second)


def test_a_deployment_is_the_same_driven_on_two_workers(tmp_path) -> None:
    from typer.testing import CliRunner

    from s2s.cli.app import app
    from s2s.core.registry import Registry

    reg, root = Registry(tmp_path / "registry"), tmp_path  # its own: the module's newest policy stays the same
    save_track(oval(), root / "oval.json")
    policy = publish_policy(reg, publish_model(reg, "ddm", name="dyn-lively"), "p-lively", lively=True)
    for workers in (1, 2):
        result = CliRunner().invoke(app, ["--registry", str(reg.root), "deploy", "--policy", policy.ref, "--track",
                                          str(root / "oval.json"), "--ice-patches", "1", "--runs", "3", "--set",
                                          f"workers={workers}", "--name", f"workers-{workers}"], catch_exceptions=False)
        assert result.exit_code == 0, result.output
    one, two = reg.get("workers-1"), reg.get("workers-2")
    for table in ("trace.parquet", "runs.parquet"):
        timed = [c for c in pq.read_schema(one.path(table)).names if c.startswith("latency")]
        assert pq.read_table(one.path(table)).drop(timed).equals(pq.read_table(two.path(table)).drop(timed))
    states = [[(t, m) for topic, t, m in read_log(v.path("deploy.mcap")) if topic == "/vehicle/state"]
              for v in (one, two)]
    assert len(states[0]) > 100 and states[0] == states[1]


@pytest.mark.parametrize(("args", "message"), [
    (["--track", "missing.json"], "no such file"),
    (["--ice-patches", "5"], "at most 4"),
    (["--policy", "nope"], "nope"),
    (["--runs", "0"], "runs"),
])
def test_bad_deploy_input_is_one_line_and_publishes_nothing(deployed, args: list[str], message: str) -> None:
    from typer.testing import CliRunner

    from s2s.cli.app import app

    reg, summary, root, policy = deployed
    before = len(reg.list())
    base = ["--policy", policy, "--track", str(root / "oval.json")]
    result = CliRunner().invoke(app, ["--registry", str(reg.root), "deploy", *base, *args])
    assert result.exit_code != 0 and message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    assert len(reg.list()) == before



def _deploy_cli(reg, *args: str):  # noqa: ANN001, ANN202
    from typer.testing import CliRunner

    from s2s.cli.app import app

    return CliRunner().invoke(app, ["--registry", str(reg.root), "--json", "deploy", *args])


def test_a_policy_deployed_in_its_own_model_is_that_model_stepping_its_commands(deployed) -> None:
    from s2s.core.artifacts import DeploymentMeta
    from s2s.core.dynamics.models import load_model
    from s2s.core.sim import Rates, SurfaceMap, VehicleParams
    from s2s.core.track.io import load_track
    from s2s.core.transfer.learned_car import LearnedCar

    reg, summary, root, policy = deployed
    result = _deploy_cli(reg, "--policy", policy, "--track", str(root / "oval.json"), "--runs", "1", "--sim",
                         "learned", "--set", "log=false")
    assert result.exit_code == 0, result.output
    version = reg.get(json.loads(result.stdout)["ref"], kind="evaluation")
    model = reg.get("dyn-bicycle")
    meta = DeploymentMeta.of(version)
    assert (meta.backend, meta.learned_model) == ("learned", model.ref) and version.name.endswith("-learned")
    assert model.ref in {reg.resolve(parent).ref for parent in version.parents}
    # Replayed through the model from the run's start, its commands give back every state of its trace.
    trace = pq.read_table(version.path("trace.parquet")).to_pydict()
    start = pq.read_table(version.path("runs.parquet")).to_pylist()[0]
    track = load_track(str(version.path("track.json")))
    heading = float(track.heading(start["start_s_m"]))
    x, y = track.position(start["start_s_m"]) + start["start_d_m"] * np.array([-math.sin(heading), math.cos(heading)])
    car = LearnedCar(load_model(model.root), VehicleParams(), SurfaceMap(), Rates())
    car.reset(float(x), float(y), heading + start["start_heading_rad"], start["start_speed_mps"])
    for k, (tau, delta) in enumerate(zip(trace["tau"], trace["delta"])):
        state = car.step(tau, delta)
        assert (state.x, state.y, state.vx) == pytest.approx((trace["x"][k], trace["y"][k], trace["vx"][k]), abs=1e-6)
    on_pybullet = pq.read_table(reg.get(summary["ref"]).path("trace.parquet"))
    assert list(trace) == on_pybullet.column_names and trace["x"][5] != on_pybullet.column("x")[5].as_py()


def test_scheduled_waypoints_record_how_far_the_car_fell_behind(deployed) -> None:
    from s2s.core.artifacts import DeploymentMeta

    reg, _, root, policy = deployed
    result = _deploy_cli(reg, "--policy", policy, "--track", str(root / "oval.json"), "--runs", "1", "--set",
                         "waypoints=schedule", "--set", "log=false", "--name", "deploy-scheduled")
    assert result.exit_code == 0, result.output
    version = reg.get("deploy-scheduled")
    lag = np.array(pq.read_table(version.path("trace.parquet")).column("lag_m").to_pylist())
    assert DeploymentMeta.of(version).waypoints == "schedule" and lag[0] == 0.0 and np.abs(lag).max() > 1.0


@pytest.mark.parametrize(("args", "message"), [
    (["--controller", "expert", "--sim", "learned"], "--set dynamics=REF"),
    (["--controller", "expert", "--set", "dynamics=dyn-bicycle"], "only with sim = learned"),
    (["--sim", "learned", "--ice-patches", "1", "--policy", "policy-test"], "not surface-conditioned"),
    (["--sim", "learned", "--set", "ice.mu=0.5", "--policy", "policy-test"], "the model's ice is what it learned"),
])
def test_a_learned_car_needs_a_model_and_a_model_needs_the_learned_car(deployed, args, message) -> None:
    reg, _, root, _ = deployed
    before = len(reg.list())
    result = _deploy_cli(reg, "--track", str(root / "oval.json"), *args)
    assert result.exit_code != 0 and message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert len(reg.list()) == before


def test_the_deploy_doc_names_every_trace_column_topic_and_metric(deployed) -> None:
    from s2s.core.transfer.lap import TRACE_UNITS
    from s2s.core.transfer.metrics import RUN_METRICS
    from s2s.core.transfer.outputs import EXTRA_TOPICS
    from tests.conftest import REPO

    reg, summary, *_ = deployed
    trace = pq.read_table(reg.get(summary["ref"]).path("trace.parquet"))
    assert trace.column_names == ["run", "step", *TRACE_UNITS]
    text = (REPO / "docs" / "deploy.md").read_text()
    for name in [*TRACE_UNITS, *RUN_METRICS, *EXTRA_TOPICS]:
        assert f"`{name}`" in text, f"docs/deploy.md does not describe {name}"


def test_deploy_on_putnam_as_typed_uses_the_newest_policy(deployed) -> None:
    from typer.testing import CliRunner

    from s2s.cli.app import app

    reg, *_ = deployed
    result = CliRunner().invoke(app, ["--registry", str(reg.root), "--json", "deploy", "--track", "putnam",
                                      "--ice-patches", "7", "--runs", "1"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    version = reg.get(json.loads(result.stdout)["ref"])
    assert version.name == "deploy-policy-test-putnam-ice7" and version.metadata["ice_patches"] == 7
    sites = json.loads(version.path("deployment.json").read_text())["ice_sites"]
    assert len(sites) == 7


def test_the_cross_track_error_is_split_by_curvature_with_its_inside_offset() -> None:
    """Over two laps a car runs 1 m inside three turns in four (0.5 m outside the fourth), 0.2 m left on
    straights, 2 m/s slow: the bands say so, in order, the empty one with null means."""
    from s2s.core.transfer.lap import LapResult
    from s2s.core.transfer.offsets import CURVATURE_BANDS, tracking_by_curvature

    track = oval()
    s = np.linspace(0.0, 2 * track.length, 4000, endpoint=False)  # unwrapped: the second lap wraps
    kappa = track.sample(track.smoothed_curvature(20.0), s)
    curved, outside = np.abs(kappa) >= 0.002, np.arange(len(s)) % 4 == 0
    d = np.where(curved, np.sign(kappa) * np.where(outside, -0.5, 1.0), 0.2)
    trace = {"s_m": list(s), "d_m": list(d), "speed": [18.0] * len(s), "ref_speed": [20.0] * len(s)}
    bands = tracking_by_curvature([LapResult("lap", track.length, 100.0, trace)], track)
    assert [b.curvature_lo for b in bands] == list(CURVATURE_BANDS[:-1]) and bands[-1].curvature_hi is None
    assert bands[0].cte_m == pytest.approx(0.2) and sum(b.steps for b in bands) == len(s)
    for band in (b for b in bands[1:] if b.steps):
        share = outside[curved & (np.abs(kappa) >= band.curvature_lo)
                        & (np.abs(kappa) < (band.curvature_hi or np.inf))].mean()
        assert band.cte_m == pytest.approx(0.5 * share + 1.0 * (1 - share))
        assert band.inside_m == pytest.approx(-0.5 * share + 1.0 * (1 - share))  # inside > 0, outside < 0
        assert band.speed_error_mps == pytest.approx(-2.0)
    assert any(b.steps == 0 and b.cte_m is None for b in bands)  # the oval has no hairpin
