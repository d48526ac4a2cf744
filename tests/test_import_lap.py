"""``s2s track import-lap``: a recorded drive of the PyBullet car, exported as someone else's telemetry."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from s2s.core.geometry import offset_polyline
from s2s.core.sim import PyBulletCar, VehicleParams
from s2s.core.telemetry.laps import choose_lap, gate_at, split_laps
from s2s.core.telemetry.table import ColumnMap, TelemetryError, read_telemetry
from s2s.core.track.io import load_track
from s2s.core.track.speed import SpeedProfileConfig, lap_time, speed_profile
from s2s.core.track.track import Track
from s2s.core.transfer.expert import ExpertConfig, ExpertController
from s2s.core.transfer.lap import LapLimits, LapReference, Start, lap_steps
from s2s.core.transfer.reference import PROJECTION
from tests.test_track import oval

RATE_HZ = 25.0
FT = 0.3048


@pytest.fixture(scope="module")
def drive() -> dict[str, np.ndarray]:
    """The expert driving the PyBullet car round a 523 m oval from a standing start 30 m before the line, for
    2.4 laps (an open track of the oval laid end to end); its physics states at 25 Hz: t (s), x, y (m), vx,
    vy (m/s)."""
    circuit = oval(straight=120.0, radius=45.0)
    n = len(circuit.xy)
    xy = np.vstack([circuit.xy[-30:], circuit.xy, circuit.xy, circuit.xy[: int(0.4 * n)]])
    width = np.full(len(xy), 5.0)
    course = Track("ovals", xy, width, width, closed=False)
    reference = LapReference(course, speed_profile(course, SpeedProfileConfig()))
    sim = PyBulletCar()
    try:
        expert = ExpertController(reference, VehicleParams(), 0.1, ExpertConfig(), None)
        states = [s for step in lap_steps(sim, expert, reference, Start(0.0, 0.0, 0.0, 0.5), LapLimits(), PROJECTION)
                  for s in step.substeps]
    finally:
        sim.close()
    every = int(round(1 / (RATE_HZ * (states[1].t - states[0].t))))
    kept = states[::every]
    return {"t": np.array([s.t for s in kept]), "x": np.array([s.x for s in kept]),
            "y": np.array([s.y for s in kept]), "vx": np.array([s.vx for s in kept]),
            "vy": np.array([s.vy for s in kept]), "circuit_length": np.array(circuit.length)}


def _foreign_csv(drive: dict, path: Path, gap_after_s: float | None = None) -> Path:
    """Telemetry as another tool writes it: a `#` header with units, feet and km/h, epoch timestamps."""
    keep = np.ones(len(drive["t"]), dtype=bool)
    if gap_after_s is not None:  # the logger dropped a second of samples
        keep &= ~((drive["t"] > gap_after_s) & (drive["t"] < gap_after_s + 1.0))
    rows = ["# stamp(s),pos_e(ft),pos_n(ft),vel_fwd(km/h),vel_left(km/h),note"]
    for k in np.flatnonzero(keep):
        rows.append(f"{1692117187.5 + drive['t'][k]:.5f},{drive['x'][k] / FT:.4f},{drive['y'][k] / FT:.4f},"
                    f"{drive['vx'][k] * 3.6:.4f},{drive['vy'][k] * 3.6:.4f},ok")
    path.write_text("\n".join(rows) + "\n")
    return path


MAPPING = ["--column", "time=stamp", "--column", "x=pos_e", "--column", "y=pos_n", "--column", "vx=vel_fwd",
           "--column", "vy=vel_left"]


def test_a_foreign_csv_becomes_the_lap_the_car_drove(drive, tmp_path: Path, cli) -> None:
    source = _foreign_csv(drive, tmp_path / "drive.csv", gap_after_s=5.0)
    result = cli("track", "import-lap", str(source), "--out", str(tmp_path / "lap.json"), "--width", "9", *MAPPING,
                 "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert [row["lap"] for row in summary["laps"]] == [0, 1]  # 2.4 laps driven: two complete between crossings
    track = load_track(tmp_path / "lap.json")
    circuit = float(drive["circuit_length"])
    assert track.closed and track.length == pytest.approx(circuit, rel=0.02)
    assert summary["max_offset_m"] < 0.1  # the centre-line is the line the car drove, corners not cut
    assert np.allclose(track.w_left, 4.5) and np.allclose(track.w_right, 4.5)
    # The reference speed is the recorded one: the car's speed where it passed each point.
    speed = np.hypot(drive["vx"], drive["vy"])
    lap = next(row for row in summary["laps"] if row["lap"] == summary["lap"])
    assert track.v_ref.max() == pytest.approx(lap["top_speed_mps"], rel=0.05)
    assert lap_time(track, track.v_ref) == pytest.approx(lap["time_s"], rel=0.02)  # driven at it: the lap's time
    assert speed.max() == pytest.approx(track.v_ref.max(), rel=0.05)


def test_the_same_drive_from_parquet_in_si_units_gives_the_same_track(drive, tmp_path: Path, cli) -> None:
    csv_out, pq_out = tmp_path / "a.json", tmp_path / "b.json"
    cli("track", "import-lap", str(_foreign_csv(drive, tmp_path / "d.csv")), "--out", str(csv_out), *MAPPING)
    pq.write_table(pa.table({"time": drive["t"], "x": drive["x"], "y": drive["y"], "vx": drive["vx"],
                             "vy": drive["vy"]}), tmp_path / "d.parquet")
    result = cli("track", "import-lap", str(tmp_path / "d.parquet"), "--out", str(pq_out))
    assert result.exit_code == 0, result.output
    a, b = load_track(csv_out), load_track(pq_out)
    assert a.length == pytest.approx(b.length, abs=0.05)
    assert np.abs(a.v_ref - b.v_ref).max() < 0.05 and np.abs(a.xy - b.xy).max() < 0.05


def test_laps_are_split_at_the_start_line_a_user_names(drive) -> None:
    telemetry = read_telemetry_from(drive)
    laps = split_laps(telemetry, gate_at(telemetry, start=(-60.0, 0.0)))  # 60 m past the line: passed 3 times
    assert len(laps) == 2 and all(lap.length_m == pytest.approx(float(drive["circuit_length"]), rel=0.02)
                                  for lap in laps)
    assert choose_lap(laps, telemetry).time_s == min(lap.time_s for lap in laps)
    with pytest.raises(TelemetryError, match="--lap 5: the drive has laps 0 to 1"):
        choose_lap(laps, telemetry, 5)


def read_telemetry_from(drive: dict) -> object:
    from s2s.core.telemetry.table import Telemetry

    return Telemetry("generated", drive["t"], np.column_stack([drive["x"], drive["y"]]),
                     np.hypot(drive["vx"], drive["vy"]))


@pytest.mark.parametrize("text, mapping, message", [
    ("time(s),x(m),y(m)\n0,0,0\n1,1,0\n1,2,0\n", {}, "time is not strictly increasing (sample 2"),
    ("x(m),y(m)\n0,0\n1,1\n2,2\n", {}, "no time column"),
    ("time(s),x(furlong),y(m)\n0,0,0\n1,1,0\n2,2,0\n", {}, "unit 'furlong' is not a length unit"),
    ("time(s),x(m),y(m)\n0,0,0\n1,1,0\n2,2,0\n", {"speed": "velocity"}, "--column speed=velocity: no such"),
    ("0,0,0\n1,1,0\n2,2,0\n", {}, "the first line is data, not a header"),
    ("time(s),x(m),y(m)\n\n0,0,0\n\n1,1\n", {}, "line 5 has 2 fields, the header 3"),
    ("time(s),x(m),x(m),y(m)\n0,0,0,0\n1,1,1,0\n2,2,2,0\n", {}, "column 'x(m)' appears twice"),
    ("time(s),x(m),y(m)\n0,0,0\n1,oops,0\n2,2,0\n", {}, "column 'x(m)' is not a number at sample 1"),
])
def test_malformed_telemetry_is_one_line_naming_the_file(tmp_path: Path, text: str, mapping: dict,
                                                          message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(TelemetryError, match=re.escape(message)) as err:
        read_telemetry(path, ColumnMap(mapping))
    assert str(path) in str(err.value)


def test_a_drive_that_never_closes_a_lap_is_refused_and_nothing_is_written(tmp_path: Path, cli) -> None:
    t = np.arange(0, 60, 0.04)
    path = tmp_path / "straight.csv"
    path.write_text("time(s),x(m),y(m)\n" + "\n".join(f"{a:.2f},{20 * a:.3f},0" for a in t) + "\n")
    result = cli("track", "import-lap", str(path), "--out", str(tmp_path / "lap.json"))
    assert result.exit_code != 0 and "no complete lap" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not list(tmp_path.glob("*.json*"))


def test_widths_come_from_boundary_files_in_either_order(drive, tmp_path: Path, cli) -> None:
    circuit = oval(straight=120.0, radius=45.0)
    files = []
    for side, offset in (("inner", -4.0), ("outer", 3.0)):  # the oval runs clockwise: its inside is on the right
        edge = offset_polyline(np.vstack([circuit.xy, circuit.xy[:1]]), offset)
        path = tmp_path / f"{side}.csv"
        path.write_text("x,y,z\n" + "\n".join(f"{x:.3f},{y:.3f},0" for x, y in edge) + "\n")
        files.append(str(path))
    source = str(_foreign_csv(drive, tmp_path / "d.csv"))
    for order in (files, files[::-1]):
        result = cli("track", "import-lap", source, "--out", str(tmp_path / "lap.json"), "--bounds", *order, *MAPPING)
        assert result.exit_code == 0, result.output
        track = load_track(tmp_path / "lap.json")
        assert np.abs(track.w_left + track.w_right - 7.0).max() < 0.2  # the edges are 7 m apart everywhere
        assert abs(np.median(track.w_left) - 3.0) < 0.3 and abs(np.median(track.w_right) - 4.0) < 0.3
    result = cli("track", "import-lap", source, "--out", str(tmp_path / "bad.json"), "--bounds", files[0], files[0],
                 *MAPPING)
    assert result.exit_code != 0 and "both lie on the same side" in result.stderr
    assert not (tmp_path / "bad.json").exists()


def test_an_mcap_topic_of_json_messages_gives_the_same_track_as_the_csv(drive, tmp_path: Path, cli) -> None:
    from mcap.writer import Writer

    path = tmp_path / "drive.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        schema = writer.register_schema("odom", "jsonschema", b"{}")
        odom = writer.register_channel("/odom", "json", schema)
        other = writer.register_channel("/status", "json", schema)
        for k in range(len(drive["t"])):
            stamp = int(round(drive["t"][k] * 1e9)) + 1_692_117_187_000_000_000
            message = {"pose": {"px": drive["x"][k], "py": drive["y"][k], "yaw": 0.0},
                       "twist": {"vx": drive["vx"][k], "vy": drive["vy"][k]}, "frame": "map"}
            writer.add_message(odom, log_time=stamp, data=json.dumps(message).encode(), publish_time=stamp)
            writer.add_message(other, log_time=stamp, data=b'{"ok": true}', publish_time=stamp)
        writer.finish()
    result = cli("track", "import-lap", str(path), "--out", str(tmp_path / "a.json"), "--column", "x=px",
                 "--column", "y=pose.py")
    assert result.exit_code != 0 and "--topic" in result.stderr  # two JSON topics: which one?
    result = cli("track", "import-lap", str(path), "--out", str(tmp_path / "a.json"), "--topic", "/odom",
                 "--column", "x=px", "--column", "y=pose.py")
    assert result.exit_code == 0, result.output
    cli("track", "import-lap", str(_foreign_csv(drive, tmp_path / "d.csv")), "--out", str(tmp_path / "b.json"),
        *MAPPING)
    a, b = load_track(tmp_path / "a.json"), load_track(tmp_path / "b.json")
    assert a.length == pytest.approx(b.length, abs=0.05) and np.abs(a.v_ref - b.v_ref).max() < 0.05


def test_a_file_that_is_not_mcap_is_one_line_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    path.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    with pytest.raises(TelemetryError, match="not a readable MCAP file") as err:
        read_telemetry(path)
    assert str(path) in str(err.value)


def test_a_byte_order_mark_and_repeated_gps_fixes_still_give_the_laps(drive, tmp_path: Path) -> None:
    """A logger at 25 Hz whose GPS updates at 12.5 Hz writes each fix twice; Excel adds a BOM."""
    held = {key: np.repeat(value[::2], 2)[: len(value)] if key in ("x", "y") else value
            for key, value in drive.items() if key != "circuit_length"}
    path = tmp_path / "gps.csv"
    rows = ["time(s),x(m),y(m),speed(m/s)"] + [f"{a:.4f},{b:.4f},{c:.4f},{d:.4f}" for a, b, c, d in
                                               zip(held["t"], held["x"], held["y"], np.hypot(held["vx"], held["vy"]))]
    path.write_text("\ufeff" + "\n".join(rows) + "\n", encoding="utf-8")
    telemetry = read_telemetry(path)
    laps = split_laps(telemetry, gate_at(telemetry))
    assert len(laps) == 2 and all(lap.length_m == pytest.approx(float(drive["circuit_length"]), rel=0.01)
                                  for lap in laps)


def test_a_parquet_timestamp_column_is_read_as_seconds(drive, tmp_path: Path) -> None:
    stamps = pa.array((drive["t"] * 1e9).astype(np.int64) + 1_692_117_187_000_000_000, type=pa.timestamp("ns"))
    pq.write_table(pa.table({"time": stamps, "x": drive["x"], "y": drive["y"], "vx": drive["vx"],
                             "vy": drive["vy"]}), tmp_path / "ts.parquet")
    telemetry = read_telemetry(tmp_path / "ts.parquet")
    assert telemetry.t[-1] == pytest.approx(drive["t"][-1] - drive["t"][0], abs=1e-6)


def test_a_start_off_the_drive_and_a_lap_too_sparse_to_fit_write_nothing(drive, tmp_path: Path, cli) -> None:
    source = str(_foreign_csv(drive, tmp_path / "d.csv"))
    result = cli("track", "import-lap", source, "--out", str(tmp_path / "a.json"), "--start", "5000,5000", *MAPPING)
    assert result.exit_code != 0 and "from the drive" in result.stderr and not (tmp_path / "a.json").exists()
    # Lap 1 with only a few samples: the track is lap 0, and lap 1 is listed without a peak, not an error.
    sparse = tmp_path / "sparse.csv"
    lines = (tmp_path / "d.csv").read_text().splitlines()
    t = np.array([float(line.split(",")[0]) for line in lines[1:]]) - 1692117187.5
    telemetry = read_telemetry_from(drive)
    laps = split_laps(telemetry, gate_at(telemetry))
    keep = [lines[0]] + [line for k, line in enumerate(lines[1:])
                         if not (laps[1].t0 + 0.05 < t[k] < laps[1].t1 - 0.05) or k % 300 == 0]
    sparse.write_text("\n".join(keep) + "\n")
    result = cli("track", "import-lap", str(sparse), "--out", str(tmp_path / "b.json"), "--lap", "0", "--json",
                 *MAPPING)
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)["laps"]
    assert rows[0]["peak_lateral_mps2"] is not None and rows[1]["peak_lateral_mps2"] is None
    assert (tmp_path / "b.json").exists()
    result = cli("track", "import-lap", str(sparse), "--out", str(tmp_path / "c.json"), "--lap", "1", *MAPPING)
    assert result.exit_code != 0 and "too few for a track" in result.stderr and not (tmp_path / "c.json").exists()


def test_boundary_files_may_have_comments_before_their_header_but_not_one_point(tmp_path: Path) -> None:
    from s2s.core.track.bounds import read_polyline
    from s2s.core.track.track import TrackError

    path = tmp_path / "edge.csv"
    path.write_text("# surveyed 2023\nx,y\n0,0\n10,0\n20,1\n")
    assert read_polyline(path).shape == (3, 2)
    path.write_text("x,y\n0,0\n0,0\n")
    with pytest.raises(TrackError, match="a boundary is a line along the track"):
        read_polyline(path)


def test_an_xy_centre_line_becomes_a_track_closed_when_its_ends_meet(tmp_path: Path, cli) -> None:
    circuit = oval(straight=120.0, radius=45.0)
    sparse = circuit.xy[::5]  # every 5 m
    path = tmp_path / "centre.csv"
    path.write_text("x,y\n" + "\n".join(f"{x:.3f},{y:.3f}" for x, y in sparse) + "\n")
    result = cli("track", "import-xy", str(path), "--out", str(tmp_path / "loop.json"), "--w-left", "3",
                 "--w-right", "4", "--json")
    assert result.exit_code == 0, result.output
    track = load_track(tmp_path / "loop.json")
    assert track.closed and track.length == pytest.approx(circuit.length, rel=0.01) and track.v_ref is None
    assert np.allclose(track.w_left, 3.0) and np.allclose(track.w_right, 4.0)
    assert [t.direction for t in track.turns()] == [t.direction for t in circuit.turns()]
    half = tmp_path / "half.csv"
    half.write_text("x,y\n" + "\n".join(f"{x:.3f},{y:.3f}" for x, y in sparse[: len(sparse) // 2]) + "\n")
    assert cli("track", "import-xy", str(half), "--out", str(tmp_path / "road.json")).exit_code == 0
    assert not load_track(tmp_path / "road.json").closed
