"""Tracks: the shipped Putnam Park layout, track files, Frenet lookups, the reference lap and the ice sites."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from s2s.core.track.ice import IcePatchConfig, ice_sites
from s2s.core.track.io import load_track, save_track
from s2s.core.track.speed import SpeedProfileConfig, lap_time, speed_profile
from s2s.core.track.track import Track, TrackError
from s2s.core.track.zaggy import PUTNAM, convert
from s2s.core.transfer.reference import LapReference

ZAGGY = Path(__file__).parent / "data" / "tracks" / "putnam-park.zaggy.json"
PUBLISHED_TURNS = "RRRLRRRLRR"  # T1–T10 of the published 10-turn course, clockwise from the start line


def oval(straight: float = 100.0, radius: float = 40.0, step: float = 1.0, width: float = 5.0) -> Track:
    """A closed, clockwise stadium: two straights joined by two half circles (for exact checks)."""
    pts = []
    for x in np.arange(0.0, straight, step):  # bottom straight, heading west… then round clockwise
        pts.append((-x, 0.0))
    for a in np.arange(0.0, math.pi, step / radius):
        pts.append((-straight - radius * math.sin(a), radius - radius * math.cos(a)))
    for x in np.arange(0.0, straight, step):
        pts.append((-straight + x, 2 * radius))
    for a in np.arange(0.0, math.pi, step / radius):
        pts.append((radius * math.sin(a), radius + radius * math.cos(a)))
    xy = np.array(pts)
    return Track("oval", xy, np.full(len(xy), width), np.full(len(xy), width))


def test_putnam_is_the_clockwise_ten_turn_course_at_one_metre_spacing() -> None:
    track = load_track("putnam")
    turns = track.turns()
    assert "".join(t.direction for t in turns) == PUBLISHED_TURNS
    assert track.clockwise and track.closed
    # The published course is 2.865 km; the converted MIT trace runs inside the corners (docs/tracks.md).
    assert 2800.0 <= track.length <= 2830.0
    assert np.allclose(np.diff(track.s), 1.0, atol=0.01)
    assert np.allclose(track.w_left + track.w_right, 9.0)
    # The layout decisions: no excursion off the main straight, no chicane kink (both sharp and short).
    assert min(t.min_radius_m for t in turns) > 25.0
    main_straight = [t for t in turns if t.apex_m < 450 or t.apex_m > 2700]
    assert main_straight == []


def test_the_shipped_putnam_file_is_what_the_converter_makes() -> None:
    shipped, converted = load_track("putnam"), convert(ZAGGY, PUTNAM)
    assert len(shipped.xy) == len(converted.xy)
    assert np.abs(shipped.xy - converted.xy).max() < 2e-3  # the file keeps millimetres
    assert shipped.notes == converted.notes and "MIT" in shipped.notes[0]


def test_frenet_projection_finds_arc_length_and_signed_offset() -> None:
    track = oval()
    s, d = track.project(np.array([-50.0, 2.0]))  # 50 m along the first straight, 2 m to the right of travel
    assert s == pytest.approx(50.0, abs=1e-6) and d == pytest.approx(-2.0, abs=1e-6)
    s, d = track.project(np.array([-50.0, -3.0]))
    assert d == pytest.approx(3.0, abs=1e-6)
    # Near the line, the window keeps the projection on the part of the lap the car is on.
    s, _ = track.project(np.array([0.5, 0.0]), near_s=track.length - 2.0)
    assert s == pytest.approx(track.length - 0.5, abs=0.05)


def test_a_clockwise_oval_has_two_right_turns_of_half_a_circle_each() -> None:
    turns = oval().turns()
    assert [t.direction for t in turns] == ["R", "R"]
    assert all(abs(math.degrees(t.angle_rad)) == pytest.approx(180.0, abs=5.0) for t in turns)
    assert all(t.min_radius_m == pytest.approx(40.0, rel=0.05) for t in turns)


def test_speed_profile_meets_the_lateral_acceleration_limit_and_brakes_in_time() -> None:
    track, cfg = oval(straight=300.0), SpeedProfileConfig()
    v = speed_profile(track, cfg)
    corner = np.sqrt(cfg.lateral_fraction * cfg.mu * 9.81 * 40.0)
    apex = track.turns()[0].apex_m
    assert track.sample(v, apex) == pytest.approx(corner, rel=0.03)
    dv2 = np.diff(np.concatenate([v, v[:1]]) ** 2) / (2 * np.diff(track.s))
    assert dv2.max() <= cfg.accel_mps2 * 1.01 and dv2.min() >= -cfg.brake_mps2 * 1.01
    assert v.max() > corner + 5  # it does speed up on the straights
    assert speed_profile(track, cfg, scale=0.5) == pytest.approx(0.5 * v)
    assert lap_time(track, v) == pytest.approx(LapReference(track, v).lap_time)


def test_lookahead_waypoints_step_along_the_profile_and_wrap_over_the_line() -> None:
    track = oval()
    v = np.full(len(track.xy), 10.0)
    reference = LapReference(track, v)
    points = reference.waypoints(track.length - 5.0, 10, 0.1)  # 10 m/s × 0.1 s = 1 m apart, across the line
    steps = np.linalg.norm(np.diff(points[:, :2], axis=0), axis=1)
    assert np.allclose(steps, 1.0, atol=0.02)
    assert np.linalg.norm(points[-1, :2] - track.position(5.0)) < 0.05
    assert np.allclose(points[:, 3], 10.0)


def test_ice_sites_are_deterministic_apart_and_at_corner_entries_and_apexes() -> None:
    track, cfg = load_track("putnam"), IcePatchConfig()
    sites = ice_sites(track, 7, cfg)
    assert sites == ice_sites(track, 7, cfg)
    assert [site.index for site in sites] == list(range(7))
    assert {site.kind for site in sites} == {"entry", "mid-corner"}
    spans = sorted(site.span(cfg) for site in sites)
    assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:]))
    turns = track.turns()
    for site in sites:
        centre = (site.s0 + site.s1) / 2
        target = turns[site.turn].start_m if site.kind == "entry" else turns[site.turn].apex_m
        assert centre == pytest.approx(target)
    assert ice_sites(track, 0, cfg) == []
    with pytest.raises(TrackError, match="at most 20"):
        ice_sites(track, 21, cfg)


def test_a_track_survives_a_json_round_trip(tmp_path: Path) -> None:
    track = oval().with_speed(np.full(len(oval().xy), 12.0))
    save_track(track, tmp_path / "oval.json")
    again = load_track(tmp_path / "oval.json")
    assert np.allclose(again.xy, track.xy, atol=1e-3) and np.allclose(again.v_ref, 12.0)
    assert again.closed and again.length == pytest.approx(track.length, abs=0.01)


def test_csv_tracks_load_in_the_s2s_and_the_tumftm_layouts(tmp_path: Path) -> None:
    track = oval()
    rows = "\n".join(f"{x:.3f},{y:.3f},5,5" for x, y in track.xy)
    (tmp_path / "ours.csv").write_text("x_m,y_m,w_left_m,w_right_m\n" + rows + "\n")
    (tmp_path / "tumftm.csv").write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + rows + "\n")
    (tmp_path / "open.csv").write_text("# closed: false\nx_m,y_m,w_left_m,w_right_m\n" + rows + "\n")
    for name in ("ours", "tumftm"):
        loaded = load_track(tmp_path / f"{name}.csv")
        assert loaded.closed and loaded.length == pytest.approx(track.length, abs=0.01)
    assert not load_track(tmp_path / "open.csv").closed


@pytest.mark.parametrize(("text", "message"), [
    ("x_m,y_m,w_left_m\n0,0,1\n1,0,1\n2,0,1\n3,0,1\n", "missing w_right"),
    ("x_m,y_m,w_left_m,w_right_m\n0,0,1,1\n1,zero,1,1\n", "data row 2, y_m = 'zero' is not a number"),
    ("x_m,y_m,w_left_m,w_right_m,speed\n0,0,1,1,1\n", "unknown column"),
    ("x_m,y_m,w_left_m,w_right_m\n0,0,1,1\n10,0,1,1\n", "need at least 4"),
    ("x_m,y_m,w_left_m,w_right_m\n" + "".join(f"{i * 30},0,1,1\n" for i in range(4)) + "nan,0,1,1\n",
     "NaN or infinite"),
    ("x_m,y_m,w_left_m,w_right_m\n" + "".join(f"{i * 30},0,-1,1\n" for i in range(5)), "w_left must be in"),
    ("", "no header row"),
])
def test_bad_track_files_get_one_line_errors(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(TrackError, match=message) as err:
        load_track(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize("text", ["{", "[]", '{"format": "other/9"}', '{"x_m": [0, 1], "y_m": [0]}',
                                  '{"x_m": "abc", "y_m": [], "w_left_m": [], "w_right_m": []}'])
def test_bad_json_tracks_get_one_line_errors(tmp_path: Path, text: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(TrackError):
        load_track(path)


def test_an_unknown_track_name_lists_the_shipped_ones() -> None:
    with pytest.raises(TrackError, match="putnam"):
        load_track("nurburgring")


def test_the_cli_converts_the_gps_polyline_into_the_shipped_putnam_file(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from s2s.cli.app import app

    out = tmp_path / "putnam.json"
    result = CliRunner().invoke(app, ["track", "import-zaggy", str(ZAGGY), "--out", str(out), "--name", "putnam",
                                      "--drop", "4-36", "--drop", "159-174"])
    assert result.exit_code == 0, result.output
    assert np.array_equal(load_track(out).xy, load_track("putnam").xy)
    shown = CliRunner().invoke(app, ["--json", "track", "show", str(out), "--ice-patches", "7"])
    assert shown.exit_code == 0 and len(json.loads(shown.stdout)["ice_sites"]) == 7
    bad = CliRunner().invoke(app, ["track", "import-zaggy", str(ZAGGY), "--out", str(out), "--drop", "4-x"])
    assert bad.exit_code == 2 and "--drop '4-x'" in bad.stderr


def test_track_show_gives_a_turning_sense_only_to_a_lap(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from s2s.cli.app import app

    s = np.linspace(0.0, 400.0, 401)
    width = np.full(len(s), 4.0)
    road = Track("s-bend", np.stack([s, 30.0 * np.sin(s / 60.0)], -1), width, width, closed=False)
    save_track(road, tmp_path / "road.json")
    save_track(oval(), tmp_path / "oval.json")
    shown = {name: CliRunner().invoke(app, ["--json", "track", "show", str(tmp_path / f"{name}.json")])
             for name in ("road", "oval")}
    assert json.loads(shown["road"].stdout)["direction"] is None
    assert json.loads(shown["oval"].stdout)["direction"] == "clockwise"
    human = CliRunner().invoke(app, ["track", "show", str(tmp_path / "road.json")])
    assert "wise" not in human.stdout and ", open," in human.stdout
