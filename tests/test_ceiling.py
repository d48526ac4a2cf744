"""The transfer protocol's ceilings and diagnostics: the expert controllers, the reference-lap profiles, the
development track, and the description of where a run lost control."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from s2s.core.sim import PyBulletCar, SurfaceTypes, VehicleParams
from s2s.core.track.ice import IcePatchConfig, ice_sites
from s2s.core.track.io import load_track, save_track
from s2s.core.track.speed import PROFILES, SpeedProfileConfig, lap_time, profile_name, speed_profile
from s2s.core.transfer.diagnose import corner_at, diagnose
from s2s.core.transfer.expert import ExpertConfig, ExpertController, grip_capped_speed
from s2s.core.transfer.ice import ice_surface_map
from s2s.core.transfer.lap import LapLimits, LapResult, Start, run_lap
from s2s.core.transfer.reference import PROJECTION, LapReference
from tests.test_track import oval

ICE = IcePatchConfig(length_m=30.0, zone_m=6.0)


def _oval_with_ice(patches: int):
    track = oval(straight=150.0, radius=35.0, width=4.5)
    reference = LapReference(track, speed_profile(track, SpeedProfileConfig()))
    sites = ice_sites(track, patches, ICE)
    return track, reference, sites, ice_surface_map(track, sites, ICE, SurfaceTypes())


def _drive(reference: LapReference, surface, privileged: bool) -> LapResult:
    sim = PyBulletCar(surface_map=surface)
    try:
        expert = ExpertController(reference, VehicleParams(), 0.1, ExpertConfig(), surface if privileged else None)
        return run_lap(sim, expert, reference, Start(0.0, 0.0, 0.0, float(reference.v[0])), LapLimits(), PROJECTION)
    finally:
        sim.close()


def test_the_race_envelope_reference_matches_the_recorded_putnam_lap() -> None:
    """The default reference is calibrated to the recorded fastest lap: 160.4 s, 28.0 m/s top, 17.7 mean."""
    putnam = load_track("putnam")
    v = speed_profile(putnam, PROFILES["race-envelope"])
    assert lap_time(putnam, v) == pytest.approx(160.4, abs=3.0)
    assert v.max() == pytest.approx(28.0) and putnam.length / lap_time(putnam, v) == pytest.approx(17.7, abs=0.5)
    lateral_g = v**2 * np.abs(putnam.curvature()) / 9.81
    assert lateral_g.max() < 0.45
    assert lap_time(putnam, speed_profile(putnam, PROFILES["grip-limit"])) == pytest.approx(115.4, abs=1.0)
    assert profile_name(SpeedProfileConfig()) == "race-envelope"
    assert profile_name(SpeedProfileConfig(max_speed_mps=30.0)) == "custom"


def test_the_privileged_speed_target_slows_only_where_the_grip_is_low() -> None:
    track, reference, sites, surface = _oval_with_ice(1)
    target = grip_capped_speed(reference, surface, SpeedProfileConfig())
    factor = target / reference.v
    on_ice = track.sample(factor, (sites[0].s0 + sites[0].s1) / 2)
    far = track.sample(factor, track.wrap(sites[0].s1 + track.length / 2))
    assert on_ice < 0.6 and far == pytest.approx(1.0)
    assert np.all(factor <= 1.0) and np.all(target > 0)
    # it brakes no harder than the profile allows on the grip it brakes on (ice: 0.3 of asphalt's)
    dv2 = np.diff(target**2) / np.diff(track.s[:-1])
    mu = np.array([surface.grip_at(x, y)[1].mu for x, y in track.xy])
    assert np.all(dv2 >= -2 * SpeedProfileConfig().brake_mps2 * np.maximum(mu[1:], mu[:-1]) - 1e-6)


def test_the_expert_drives_the_lap_close_to_the_centre_line() -> None:
    track, reference, _, surface = _oval_with_ice(0)
    result = _drive(reference, surface, privileged=False)
    assert result.outcome == "lap"
    assert np.mean(result.trace["cte_m"]) < 0.3
    assert abs(result.duration_s - reference.lap_time) < 0.1 * reference.lap_time


def test_only_the_privileged_expert_slows_for_ice_it_has_not_reached() -> None:
    track, reference, sites, surface = _oval_with_ice(2)
    plain, privileged = _drive(reference, surface, False), _drive(reference, surface, True)
    assert privileged.outcome == "lap"
    entry = sites[0].s0 - ICE.zone_m - 2.0  # just before the first patch's entry zone, still on asphalt

    def speed_at(result: LapResult, s: float) -> float:
        return float(np.interp(s, result.trace["s_m"], result.trace["speed"]))

    assert speed_at(privileged, entry) < 0.8 * speed_at(plain, entry)
    assert privileged.duration_s > reference.lap_time


def test_deploy_runs_an_expert_through_the_cli_and_the_report_shows_its_row(tmp_path) -> None:
    from typer.testing import CliRunner

    from s2s.cli.app import app
    from s2s.core.registry import Registry
    from s2s.core.report.build import build
    from s2s.core.report.tables import BY_KEY

    registry = Registry(tmp_path / "registry")
    track, *_ = _oval_with_ice(0)
    save_track(track, tmp_path / "oval.json")
    result = CliRunner().invoke(app, ["--registry", str(registry.root), "--json", "deploy", "--controller",
                                      "expert-privileged", "--track", str(tmp_path / "oval.json"), "--ice-patches",
                                      "2", "--runs", "1", "--set", "log=false"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    version = registry.get(json.loads(result.stdout)["ref"])
    assert version.name == "deploy-expert-privileged-oval-ice2" and version.parents == ()
    assert version.metadata["controller"] == "expert-privileged" and version.metadata["reference"] == "race-envelope"
    assert version.metrics["laps_completed"] == 1
    summary = json.loads(version.path("deployment.json").read_text(), parse_constant=_reject)
    assert summary["policy"] is None and summary["controller"] == "expert-privileged"
    # The ice-patch table's privileged-expert row reads Putnam deployments only: this one stays out of it.
    table = build(registry, BY_KEY["ice-patch"])
    assert all(source is None for source in table.sources)


@pytest.mark.parametrize(("args", "message"), [
    (["--controller", "expert", "--set", "speed.max_speed_mps=30"], "reference = custom"),
    (["--controller", "expert", "--policy", "policy-x"], "leave out --policy policy-x"),
    (["--set", "dataset=pybullet-asphalt"], "picks an expert's car"),
])
def test_contradictory_deploy_options_are_one_line_errors(tmp_path, args: list[str], message: str) -> None:
    from typer.testing import CliRunner

    from s2s.cli.app import app

    result = CliRunner().invoke(app, ["--registry", str(tmp_path / "r"), "deploy", *args])
    assert result.exit_code != 0 and message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_a_lost_run_is_described_where_the_trouble_began() -> None:
    """A synthetic run: settled until s = 120 m, then the body slides more and more until it spins."""
    track, reference, sites, _ = _oval_with_ice(1)
    steps = 60
    s = np.linspace(60.0, 180.0, steps)
    slide = np.where(s > 120.0, (s - 120.0) * 0.2, 0.0)  # vy (m/s) grows after s = 120 m
    trace = {"t": list(np.arange(steps) * 0.1), "s_m": list(s), "d_m": list(np.where(s > 120, (s - 120) / 20, 0.1)),
             "vx": [15.0] * steps, "vy": list(slide), "speed": list(np.hypot(15.0, slide)), "ref_speed": [15.0] * steps,
             "he_rad": list(np.where(s > 120.0, 0.3, 0.01)), "mu": list(np.where(s > 115.0, 0.15, 1.0)),
             "tau": [0.1] * steps, "delta": list(0.3 * np.sign(np.sin(np.arange(steps)))), "cte_m": [0.1] * steps}
    losses = diagnose([LapResult("spin", 120.0, 6.0, trace)], [60.0], [track.length], track, sites, ICE.zone_m)
    assert len(losses) == 1
    loss = losses[0]
    assert loss.outcome == "spin" and loss.onset.s_m == pytest.approx(s[np.argmax(s > 120.0)])
    assert loss.loss.s_m == pytest.approx(180.0) and loss.onset.mu == pytest.approx(0.15) and loss.on_low_grip
    assert loss.steer_reversals > 5 and loss.onset.corner == "before T1" and loss.loss.corner == "T1"
    assert loss.onset.ice == "ice 1"
    assert loss.onset.lap_pct == pytest.approx(100 * (loss.onset.s_m - 60.0) / track.length)
    assert "spin at" in loss.line() and f"s = {loss.onset.s_m:.0f} m" in loss.line()
    assert diagnose([LapResult("lap", track.length, 30.0, trace)], [60.0], [track.length], track, sites,
                    ICE.zone_m) == []


def test_corners_that_run_across_the_start_line_are_named() -> None:
    track = oval(straight=150.0, radius=35.0, width=4.5)  # its second half circle ends 8 m past the line
    assert corner_at(track, 3.0) == "T2" and corner_at(track, 40.0) == "straight"
    assert corner_at(track, 100.0) == "before T1" and corner_at(track, 200.0) == "T1"
    dev = load_track("dev-circuit")
    assert corner_at(dev, 1.0) == corner_at(dev, dev.length - 20.0) == f"T{len(dev.turns())}"


def test_the_development_track_is_a_putnam_like_circuit_of_its_own() -> None:
    dev, putnam = load_track("dev-circuit"), load_track("putnam")
    assert dev.closed and dev.clockwise and 2000 < dev.length < 3000
    turns = dev.turns()
    assert len(turns) >= 7 and {t.direction for t in turns} == {"L", "R"}
    assert min(t.min_radius_m for t in turns) < 40 and max(abs(math.degrees(t.angle_rad)) for t in turns) > 120
    assert len(ice_sites(dev, 7, IcePatchConfig())) == 7
    # its own geometry: nowhere does it follow Putnam's centre-line
    assert abs(dev.length - putnam.length) > 100


def _reject(constant: str) -> None:
    raise ValueError(f"not strict JSON: {constant}")
