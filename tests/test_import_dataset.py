"""``s2s import dataset``: a drive of the PyBullet car, exported as a foreign log, imported back."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest

from s2s.core.data.dataset import read_parquet
from s2s.core.data.mcap_log import read_log
from s2s.core.registry import Registry
from s2s.core.sim import VehicleParams
from s2s.core.stages.collect import CollectConfig, run as collect
from tests.conftest import Cli

FIRST = 19  # the 20th physics state of an episode: t = 0.1 s
RATIO = 14.0  # the foreign car's steering ratio (hand wheel : road wheel)
BRAKE_FULL_KPA = 6000.0
MAPPING = f"""
[columns]
time = "stamp"
x = "pos_e"
y = "pos_n"
yaw = "hdg"
vx = "v_fwd"
vy = "v_left"
yaw_rate = "gyro_z"
throttle = "pedal"
brake = "brake_p"
steering = "hand_wheel"

[commands]
throttle_full = 100.0
brake_full = {BRAKE_FULL_KPA}
steering = "steering-wheel"
steering_ratio = {RATIO}
"""
TINY_DISTILL = ("--model", "ddm", "--set", "epochs=2", "--set", "hidden=16", "--set", "horizon=4",
                "--set", "eval_windows=400")


@pytest.fixture(scope="module")
def native(tmp_path_factory) -> tuple[Registry, object, Path]:
    """A 60 s collect on asphalt, and its physics log exported at 25 Hz as another tool's CSV: renamed
    columns, degrees, km/h, pedal % and brake pressure, a hand-wheel angle, epoch time, 4 s between the
    episodes (the log was stopped at each reset), and a 1.5 s hole in the middle of the longest episode."""
    root = tmp_path_factory.mktemp("import")
    registry = Registry(root / "registry")
    version = collect(CollectConfig(surfaces=("asphalt",), duration="60s", seed=3, workers=1), registry,
                      show_progress=False)
    log = version.path("raw/asphalt-0.mcap")
    states = [m for topic, _, m in read_log(log, ["/vehicle/state"])]
    steer_full = VehicleParams().max_steer_rad
    lengths = {}
    for m in states:
        lengths[m["episode"]] = m["t"]
    longest = max(lengths, key=lengths.get)
    hole = (lengths[longest] / 2 - 0.75, lengths[longest] / 2 + 0.75)
    rows, offset, last_episode = ["# stamp(s),pos_e(ft),pos_n(ft),hdg(deg),v_fwd(km/h),v_left(km/h),"
                                  "gyro_z(deg/s),pedal(%),brake_p(kPa),hand_wheel(deg),driver"], 1.7e9, None
    for k, m in enumerate(states):
        if m["episode"] != last_episode:  # each episode's clock starts at 0: the log's keeps running
            offset = offset if last_episode is None else offset + states[k - 1]["t"] + 4.0
            first, last_episode = k, m["episode"]
        # From the end of the first control step (the log holds no reset state), so that the samples lie on
        # the dataset's 0.1 s grid every 0.2 s: the imported row j is then the native row j + 1.
        if k - first < FIRST or (k - first - FIRST) % 8 or (m["episode"] == longest and hole[0] < m["t"] < hole[1]):
            continue
        # A logger records the command in force from each sample on; a state message holds the command of
        # the physics step that ended at it, so the one in force from here is the next message's.
        ahead = states[k + 1] if k + 1 < len(states) and states[k + 1]["episode"] == m["episode"] else m
        tau, delta = ahead["tau"], ahead["delta"]
        rows.append(f"{offset + m['t']:.4f},{m['x'] / 0.3048:.6f},{m['y'] / 0.3048:.6f},{math.degrees(m['yaw']):.6f},"
                    f"{m['vx'] * 3.6:.6f},{m['vy'] * 3.6:.6f},{math.degrees(m['yaw_rate']):.6f},"
                    f"{max(tau, 0) * 100:.6f},{max(-tau, 0) * BRAKE_FULL_KPA:.6f},"
                    f"{math.degrees(delta * steer_full * RATIO):.6f},human")
    export = root / "drive.csv"
    export.write_text("\n".join(rows) + "\n")
    (root / "map.toml").write_text(MAPPING)
    yield registry, version, root
    registry.close()


def _import(registry: Registry, root: Path, *extra: str):
    return Cli(registry.root)("--json", "import", "dataset", str(root / "drive.csv"), "--mapping",
                              str(root / "map.toml"), *extra)


def test_the_imported_log_matches_the_native_dataset(native) -> None:
    registry, version, root = native
    result = _import(registry, root, "--name", "imported-drive")
    assert result.exit_code == 0, result.output
    imported = read_parquet(registry.get("imported-drive").path("data.parquet"))
    ours = read_parquet(version.path("data.parquet"))
    assert set(imported.column("maneuver").to_pylist()) == {"imported"}
    native_episodes = len(set(ours.column("episode").to_pylist()))
    # The 1.5 s hole in the longest episode (longer than gap_s) splits it in two.
    assert len(set(imported.column("episode").to_pylist())) == native_episodes + 1
    # Row by row, where the imported episode starts with a native one: same state, same commands.
    for episode in sorted(set(ours.column("episode").to_pylist()))[:1]:
        a = ours.filter(pc.equal(ours.column("episode"), episode))
        b = imported.filter(pc.equal(imported.column("episode"), episode))
        n = min(a.num_rows - 1, b.num_rows)
        assert n > 50
        native_rows = lambda column: a.column(column).to_numpy()[1:n + 1]  # noqa: E731
        # Every other row lies on a log sample: exact there. Between samples it is interpolated, which errs
        # where the motion turns abruptly (full throttle to full brake); the 95th percentile bounds that.
        for column, on_sample, typical in (("x", 1e-3, 0.01), ("y", 1e-3, 0.01), ("vx", 1e-3, 0.05),
                                           ("vy", 1e-3, 0.05), ("yaw_rate", 1e-3, 0.02)):
            gap = np.abs(native_rows(column) - b.column(column).to_numpy()[:n])
            assert gap[::2].max() < on_sample and np.percentile(gap, 95) < typical, f"{column}: {gap.max()}"
        # The commands held over each step: exact on a step that starts on a sample; on the others the log's
        # last sample before the step still holds for its first 0.02 s (a 25 Hz logger cannot see the change).
        for column in ("tau", "delta"):
            gap = np.abs(native_rows(column) - b.column(column).to_numpy()[:n])
            assert gap[::2].max() < 1e-4 and gap[1::2].max() <= 0.2 * 2 + 1e-4, column  # 0.02 / 0.1 of a full swing
        assert np.allclose(b.column("t").to_numpy()[:n], native_rows("t") - 0.1)
        yaw_gap = np.angle(np.exp(1j * (native_rows("yaw") - b.column("yaw").to_numpy()[:n])))
        assert np.abs(yaw_gap).max() < 1e-3
        accel = np.abs(native_rows("ax") - b.column("ax").to_numpy()[:n])
        assert np.median(accel) < 0.2  # a finite difference of 25 Hz samples against the physics' own mean
    summary = json.loads(registry.get("imported-drive").path("summary.json").read_text())
    assert summary["sources"][0]["sha256"] and summary["sources"][0]["path"].endswith("drive.csv")
    assert registry.get("imported-drive").metadata["sources"][0]["sha256"] == summary["sources"][0]["sha256"]


def test_distilling_the_imported_dataset_beats_constant_velocity(native) -> None:
    registry, _, root = native
    assert _import(registry, root, "--name", "for-distill").exit_code == 0
    result = Cli(registry.root)("--json", "distill", *TINY_DISTILL, "--dataset", "for-distill")
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.stdout)["metrics"]
    assert metrics["ade10_m"] < metrics["cv_ade10_m"]


@pytest.mark.parametrize("mapping, message", [
    ('[columns]\nthrottle = "gas"\n', 'columns.throttle = "gas" in the mapping: no such numeric column'),
    ('[commands]\nsteering = "tiller"\n', "steering"),
    ('[columns]\nx = "hdg"\ny = "pos_n"\ntime = "stamp"\nthrottle = "pedal"\nsteering = "hand_wheel"\n',
     "unit 'deg' is not a length unit"),
])
def test_a_mapping_that_does_not_fit_the_log_is_one_line_and_nothing_is_published(native, tmp_path: Path,
                                                                                  mapping: str, message: str) -> None:
    registry, _, root = native
    bad = tmp_path / "bad.toml"
    bad.write_text(mapping)
    before = {v.ref for v in registry.list()}
    result = Cli(registry.root)("import", "dataset", str(root / "drive.csv"), "--mapping", str(bad),
                                "--name", "bad-import")
    assert result.exit_code != 0 and message in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert {v.ref for v in registry.list()} == before


def _circle_log(path: Path, columns: str, seconds: float = 50.0, rate_hz: float = 20.0) -> Path:
    """A car standing 3 s, then on a 60 m circle at 15 m/s with 0.05 rad of sideslip (left turn), at
    ``rate_hz``; ``columns`` picks what the log holds besides time, position, throttle and steering."""
    t = np.arange(0.0, seconds, 1 / rate_hz)
    moving = np.clip(t - 3.0, 0.0, None)
    angle = 15.0 * moving / 60.0  # position on the circle (rad)
    x, y = 60.0 * np.sin(angle), 60.0 * (1 - np.cos(angle))
    beta = np.where(t > 3.0, 0.05, 0.0)
    yaw = angle - beta  # heading = course − sideslip
    speed = np.where(t > 3.0, 15.0, 0.0)
    data = {"time(s)": t, "x(m)": x, "y(m)": y, "throttle": np.where(t > 3.0, 0.3, 0.0),
            "steering(rad)": np.where(t > 3.0, 0.05, 0.0), "yaw(rad)": yaw, "vx(m/s)": speed * np.cos(beta),
            "vy(m/s)": speed * np.sin(beta), "surface": (t > 30.0).astype(float)}
    keep = ["time(s)", "x(m)", "y(m)", "throttle", "steering(rad)", *columns.split()]
    path.write_text(",".join(keep) + "\n" + "\n".join(",".join(f"{data[k][i]:.6f}" for k in keep)
                                                      for i in range(len(t))) + "\n")
    return path


def _rows_of(registry: Registry, name: str):
    return read_parquet(registry.get(name).path("data.parquet"))


def test_a_log_without_heading_or_velocities_gets_them_from_its_path(registry: Registry, tmp_path: Path) -> None:
    log = _circle_log(tmp_path / "bare.csv", "")
    result = Cli(registry.root)("import", "dataset", str(log), "--name", "bare")
    assert result.exit_code == 0, result.output
    rows = _rows_of(registry, "bare")
    moving = rows.filter(pc.greater(rows.column("t"), 4.0))
    # The path's direction: the heading of a car without sideslip; the body velocity all forward.
    assert np.allclose(moving.column("vx").to_numpy(), 15.0, atol=0.02)
    assert np.abs(moving.column("vy").to_numpy()).max() < 0.02
    assert np.allclose(moving.column("yaw_rate").to_numpy(), 0.25, atol=0.002)  # to the episode's last row
    assert np.allclose(moving.column("ay").to_numpy(), 15.0 * 0.25, atol=0.05)  # v²/R, no edge artefact
    standing = rows.filter(pc.less(rows.column("t"), 2.5))
    assert np.abs(standing.column("yaw_rate").to_numpy()).max() < 1e-9  # the heading held while it stands


def test_a_log_with_sideslip_keeps_it_and_cuts_long_drives_into_episodes(registry: Registry, tmp_path: Path) -> None:
    log = _circle_log(tmp_path / "full.csv", "yaw(rad) vx(m/s) vy(m/s) surface")
    result = Cli(registry.root)("import", "dataset", str(log), "--name", "full", "--set",
                                "resampling.max_episode_s=20", "--set", "commands.steering=normalised")
    assert result.exit_code == 0, result.output
    rows = _rows_of(registry, "full")
    episodes = rows.column("episode").to_numpy()
    assert sorted(set(episodes)) == [0, 1, 2]  # 50 s at most 20 s each; the last 10 s piece kept (≥ 3 s)
    moving = rows.filter(pc.greater(rows.column("t"), 4.0))
    assert np.allclose(moving.column("vy").to_numpy(), 15.0 * math.sin(0.05), atol=1e-3)
    assert np.allclose(moving.column("delta").to_numpy(), 0.05, atol=1e-9)  # normalised: δ as logged
    ice = rows.column("surface").to_numpy() == 1
    assert ice.any() and np.all(rows.column("mu").to_numpy()[ice] == pytest.approx(0.3))
    # The pieces join: the next piece starts where the last one's steps end, 20 s on.
    t_end = [float(rows.filter(pc.equal(rows.column("episode"), e)).column("t").to_numpy()[-1]) for e in (0, 1)]
    assert t_end == pytest.approx([19.9, 19.9], abs=0.051)


def test_a_log_given_twice_is_refused(registry: Registry, tmp_path: Path) -> None:
    log = _circle_log(tmp_path / "a.csv", "")
    copy = tmp_path / "b.csv"
    copy.write_bytes(log.read_bytes())
    result = Cli(registry.root)("import", "dataset", str(log), str(copy), "--name", "twice")
    assert result.exit_code != 0 and "the same file as" in result.stderr and registry.list() == []


def test_an_mcap_log_imports_like_the_csv(registry: Registry, tmp_path: Path) -> None:
    from mcap.writer import Writer

    csv_log = _circle_log(tmp_path / "c.csv", "yaw(rad) vx(m/s) vy(m/s)")
    lines = csv_log.read_text().splitlines()
    values = [[float(c) for c in line.split(",")] for line in lines[1:]]
    path = tmp_path / "c.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        channel = writer.register_channel("/car", "json", writer.register_schema("car", "jsonschema", b"{}"))
        for row in values:
            fields = dict(zip(("t", "pose.x", "pose.y", "cmd.throttle", "cmd.steering", "pose.yaw", "twist.vx",
                               "twist.vy"), row))
            message = {"t": fields["t"], "pose": {k[5:]: v for k, v in fields.items() if k.startswith("pose.")},
                       "twist": {k[6:]: v for k, v in fields.items() if k.startswith("twist.")},
                       "cmd": {k[4:]: v for k, v in fields.items() if k.startswith("cmd.")}}
            stamp = int(row[0] * 1e9)
            writer.add_message(channel, log_time=stamp, publish_time=stamp, data=json.dumps(message).encode())
        writer.finish()
    cli = Cli(registry.root)
    assert cli("import", "dataset", str(csv_log), "--name", "from-csv").exit_code == 0
    result = cli("import", "dataset", str(path), "--name", "from-mcap", "--set", "columns.steering=cmd.steering")
    assert result.exit_code == 0, result.output
    a, b = _rows_of(registry, "from-csv"), _rows_of(registry, "from-mcap")
    for column in ("x", "y", "yaw", "vx", "vy", "tau", "delta"):
        assert np.allclose(a.column(column).to_numpy(), b.column(column).to_numpy(), atol=1e-5), column
